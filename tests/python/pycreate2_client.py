"""pycreate2 (a third-party client) drives the simulator: start, safe, drive_direct, get_sensors.

Usage: pycreate2_client.py PORT. Prints one JSON object with what it saw; exits non-zero on error.
"""
import json
import sys
import time

from pycreate2 import Create2

port = sys.argv[1]
bot = Create2(port)
bot.start()
bot.safe()
before = bot.get_sensors()
started = time.monotonic()
bot.drive_direct(200, 100)  # right 200, left 100 mm/s
time.sleep(2.0)
bot.drive_direct(0, 0)
drove_s = time.monotonic() - started
time.sleep(0.5)  # let the motors spin down
after = bot.get_sensors()
print(json.dumps({
    "mode": int(after.open_interface_mode),
    "left_before": before.encoder_counts_left,
    "right_before": before.encoder_counts_right,
    "left": after.encoder_counts_left,
    "right": after.encoder_counts_right,
    "requested_right": after.velocity_right,
    "requested_left": after.velocity_left,
    "voltage_mv": after.voltage,
    "drove_s": drove_s,
}), flush=True)
