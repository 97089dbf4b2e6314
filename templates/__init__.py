"""Jinja2 prompt text (no Python logic): per-env instructions and the step guide."""
