"""dynafleet agents: the Dyna learner with symmetric and cooperative extensions (DESIGN §3-6)."""
