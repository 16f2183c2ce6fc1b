"""The dgaps command line: one thin file per command, flags in, one call to the room that does the work, a print out."""
