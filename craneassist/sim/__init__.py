"""craneassist.sim."""
