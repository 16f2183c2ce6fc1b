"""The fast in-process engine: whole runs inside compiled kernels, the same run as the processes compute."""
