"""Shipped robot configurations (data only)."""
