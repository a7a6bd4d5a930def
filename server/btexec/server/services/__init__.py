"""gRPC services: translate requests into calls on the interpreter, and events out of it."""
