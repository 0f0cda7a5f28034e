"""cadel.report."""
