"""``pph`` commands that are not DVC stages."""
