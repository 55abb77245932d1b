"""Training: the one training loop, checkpoints, the training data, and the teacher's and distillation's tasks."""
