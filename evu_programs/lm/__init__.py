"""LM configuration and the embedded local model server."""
