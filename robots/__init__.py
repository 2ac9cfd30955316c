"""manipgraph.robots — see DESIGN.md."""
