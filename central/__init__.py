"""dynafleet central: arbitration, step service, tracking, cell vision and control (DESIGN §6-7)."""
