"""cadel.identify."""
