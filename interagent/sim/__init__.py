"""The simulated two-humanoid world: MJCF, scene builder, constants. No rendering here."""
