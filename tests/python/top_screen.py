"""Runs a full-screen program on a pseudo-terminal, renders its output with pyte (a VT100
emulator) and prints two screenshots and its exit status as JSON.

Usage: top_screen.py SECONDS_1 SECONDS_2 COMMAND [ARG...]
After SECONDS_2 it types 'q' and waits up to 5 s for the program to end.
"""
import fcntl
import json
import os
import pty
import select
import struct
import sys
import termios
import time

import pyte

COLUMNS, ROWS = 120, 45


def main() -> int:
    first_at, second_at = float(sys.argv[1]), float(sys.argv[2])
    command = sys.argv[3:]
    pid, fd = pty.fork()
    if pid == 0:
        fcntl.ioctl(0, termios.TIOCSWINSZ, struct.pack("HHHH", ROWS, COLUMNS, 0, 0))
        os.environ["TERM"] = "xterm-256color"
        os.execvp(command[0], command)
    screen = pyte.Screen(COLUMNS, ROWS)
    stream = pyte.ByteStream(screen)
    shots = []
    start = time.monotonic()
    quit_sent_at = None
    status = None
    while True:
        elapsed = time.monotonic() - start
        if len(shots) == 0 and elapsed >= first_at:
            shots.append(list(screen.display))
        if len(shots) == 1 and elapsed >= second_at:
            shots.append(list(screen.display))
            os.write(fd, b"q")
            quit_sent_at = time.monotonic()
        if quit_sent_at is not None:
            done, code = os.waitpid(pid, os.WNOHANG)
            if done:
                status = os.waitstatus_to_exitcode(code)
                break
            if time.monotonic() - quit_sent_at > 5:
                os.kill(pid, 9)
                os.waitpid(pid, 0)
                status = "did not quit on q"
                break
        ready, _, _ = select.select([fd], [], [], 0.05)
        if ready:
            try:
                data = os.read(fd, 65536)
            except OSError:
                data = b""
            if data:
                stream.feed(data)
    print(json.dumps({"shots": shots, "status": status}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
