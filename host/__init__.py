"""The batch host: many reconstructions over many devices (see DESIGN.md)."""
