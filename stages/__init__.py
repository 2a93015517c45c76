"""Stages: small codecs with a JSON-able config, each knowing nothing of the others."""
