"""The learner process: socket loop and update rules."""
