"""report layer (see DESIGN.md §2)."""
