"""Residual generation (Hammerstein-Wiener) and fault classification: not written yet."""
