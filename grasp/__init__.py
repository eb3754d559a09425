"""GraspSplats grasp layer."""
