"""The worker process: socket loop, rollouts and payload builders."""
