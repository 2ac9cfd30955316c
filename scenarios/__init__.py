"""manipgraph.scenarios — see DESIGN.md."""
