"""GraspSplats application layer: engine, web UI and command line."""
