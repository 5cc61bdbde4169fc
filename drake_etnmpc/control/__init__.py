"""The team's controllers below the NMPC: reference, tension allocator, Lee cable controllers,
the geometric payload controller (baseline)."""
