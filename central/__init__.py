"""dynafleet central: arbitration, step service, tracking, cell vision and control (SPEC §6-7)."""
