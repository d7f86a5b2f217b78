"""Dual-quaternion algebra (paper §2-5) and Lie derivatives (§7-8), numpy API."""
