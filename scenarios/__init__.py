"""What to run: scenario, experiment and sweep files, their validation, and the conditions table."""
