"""The planner's modes, one module each with its own state; `planning.planner.Planner` runs them."""
