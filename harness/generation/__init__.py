"""FM generation of LARMs (generator-critic loop, prompts) and the reference compiler."""
