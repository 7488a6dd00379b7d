"""craneassist.vcam."""
