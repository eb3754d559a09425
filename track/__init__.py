"""GraspSplats track layer."""
