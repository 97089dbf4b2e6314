"""Composition of signatures into agent programs."""
