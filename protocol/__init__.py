"""The transports of the simulator: dsp (PCComm) and mavlink, each a sans-IO codec."""
