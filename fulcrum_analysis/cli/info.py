"""``info`` and ``validate``: describe and check MCAP files (issue 2 fills these in)."""
