"""Two-person kinematic reference motions: clips, the procedural library, InterHuman import."""
