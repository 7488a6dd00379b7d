"""craneassist.bridge."""
