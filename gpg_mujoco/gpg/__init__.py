"""Graph Policy Gradients: the graph-filter policy, the training loop and who runs its
episodes."""
