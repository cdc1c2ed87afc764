"""yarc (a strict third-party client) streams 100 frames and queries a list from the simulator.

yarc raises on any bad header or checksum, so 100 frames in a row prove the stream is clean.
Usage: yarc_client.py PORT. Prints one JSON object; exits non-zero on error.
"""
import json
import sys
import time

from yarc.roomba import Roomba

port = sys.argv[1]
robot = Roomba(port, brc=lambda state: None)  # a pty has no RTS line for BRC
robot.start()
queried = robot.query_list(35, 22, 43, 44)
arrivals = []


def on_frame(data):
    arrivals.append((time.perf_counter(), data[0], data[1]))
    return len(arrivals) < 100


robot.stream(on_frame, 43, 44, 35)
robot.pause_stream()
spacing = [b[0] - a[0] for a, b in zip(arrivals, arrivals[1:])]
print(json.dumps({
    "frames": len(arrivals),
    "mean_spacing_s": sum(spacing) / len(spacing),
    "min_spacing_s": min(spacing),
    "max_spacing_s": max(spacing),
    "query_mode": int(queried.OI_MODE),
    "query_voltage_mv": int(queried.VOLTAGE),
}), flush=True)
robot.close()
