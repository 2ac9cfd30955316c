"""manipgraph.estimators — see DESIGN.md."""
