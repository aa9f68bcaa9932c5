"""Data generation: source segments, the object-centric transform, batched MimicGen replay."""
