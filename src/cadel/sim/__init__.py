"""cadel.sim."""
