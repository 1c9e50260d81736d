"""dynafleet simworld: the pybullet world with its overhead camera (SPEC §7)."""
