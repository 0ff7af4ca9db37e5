"""Runtime: the clock, the fixed-rate scheduler, the bridge and its sinks."""
