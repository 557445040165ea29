"""Foundation-model backends behind one interface (vLLM in Ray actors, OpenAI-compatible servers,
an embedded CPU model). Filled by the FM-serving issue."""
