"""dynafleet simworld: the pybullet world with its overhead camera (DESIGN §7)."""
