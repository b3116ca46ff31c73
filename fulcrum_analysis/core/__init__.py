"""core layer (docs/design/layers.md)."""
