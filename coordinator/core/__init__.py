"""The coordinator process: its sans-IO core (physics, clock, rewards, losses), the phases of a run, the exchange clock, the tally, the journal and its zenoh driver."""
