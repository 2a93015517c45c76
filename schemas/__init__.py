"""JSON Schemas of the .animz format, run configs and batch manifests (package data)."""
