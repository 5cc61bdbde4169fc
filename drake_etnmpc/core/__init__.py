"""Shared numerics: rotations and quaternions, state layouts, context-shared values."""
