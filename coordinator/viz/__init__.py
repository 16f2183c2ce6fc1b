"""Watching runs in the Rerun viewer: the coordinator's tap, the observer process, recordings, replays, read-back."""
