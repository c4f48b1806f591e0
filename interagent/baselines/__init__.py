"""Baselines next to Inter-DiT: methods a user can run in its place and compare side by side."""

RETRIEVAL = "retrieval"
"""The variant name of retrieval + tracker (`baselines.retrieval`) in `generate --variant`,
`dit eval --variant` and the studio's variant list."""
