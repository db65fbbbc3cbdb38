"""The simulated world: config, formations, the MjSpec scene, physics stepping, contacts,
observations and the reward. Nothing here imports from the layers above it."""
