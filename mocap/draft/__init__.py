"""Draft a marker set from a trial (placeholder)."""
__all__: list[str] = []
