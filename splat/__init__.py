"""GraspSplats splat layer."""
