"""cadel.hardware."""
