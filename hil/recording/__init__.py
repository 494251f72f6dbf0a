"""Recording wing: MCAP files, the recorder, replay against devices or host, dump."""
