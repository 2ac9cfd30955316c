"""manipgraph.frontends — see DESIGN.md."""
