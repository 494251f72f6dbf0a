"""Recording wing: MCAP files, the recorder, replay against devices or host, dump.

schemas (topics, JSON schemas, metadata names) · mcap_writer (foxglove-sdk's writer) ·
mcap_reader (the hardened reader) · frames (the hil.CanFrame codec) · metadata ·
recorder (taps, channels, truth, the writer thread) · sources (recordings and python-can
logs read back, truth as a TruthLog) · compare · replay_devices · replay_host · replay ·
report · dump.
"""
