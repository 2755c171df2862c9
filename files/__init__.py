"""Small file-system helpers shared by every layer (standard library only)."""
