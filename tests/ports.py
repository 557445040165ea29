"""A free TCP port on 127.0.0.1, for the servers the tests start (MLflow, llama.cpp, vLLM,
Ray): the OS picks it, so tests running at once never collide."""

import socket


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
