"""dynafleet agents: the Dyna learner with symmetric and cooperative extensions (SPEC §3-6)."""
