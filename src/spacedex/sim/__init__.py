"""MuJoCo tiered-shelf world: robot, shelf, objects, cameras, tactile and the Gymnasium env."""
