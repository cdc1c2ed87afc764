"""A bare Zenoh peer (eclipse-zenoh, no reckon code) for the fleet tests: it connects where it
is told, with or without a certificate, then tries everything a stranger would: subscribe to
every robot, ask every bridge for its info, show a fake robot (a liveliness token and poses
under a made-up id), and put setpoints on the keys it is given. It prints one JSON line of
what it got.

    zenoh_peer.py --connect tls/10.0.0.1:7447 [--ca ca.pem --cert cert.pem --key key.pem]
                  --put KEY (--payload HEX | --payload-size N) --attachment HEX [--seconds 3]
"""

import argparse
import json
import time

import zenoh


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--connect", action="append", default=[])
    parser.add_argument("--ca")
    parser.add_argument("--cert")
    parser.add_argument("--key")
    parser.add_argument("--put", action="append", default=[])
    parser.add_argument("--payload", action="append", default=[], help="hex; repeat for several")
    parser.add_argument("--payload-size", type=int, action="append", default=[],
                        help="zeros of this size (repeat for several)")
    parser.add_argument("--attachment", default="")
    parser.add_argument("--fake-robot", default="intruder")
    parser.add_argument("--seconds", type=float, default=3.0)
    args = parser.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    if args.cert:
        for key, path in [
            ("root_ca_certificate", args.ca),
            ("connect_certificate", args.cert),
            ("connect_private_key", args.key),
            ("listen_certificate", args.cert),
            ("listen_private_key", args.key),
        ]:
            conf.insert_json5(f"transport/link/tls/{key}", json.dumps(path))
        conf.insert_json5("transport/link/tls/enable_mtls", "true")
        conf.insert_json5("transport/link/tls/verify_name_on_connect", "false")
    session = zenoh.open(conf)
    own = set(args.put) | {f"reckon/{args.fake_robot}/odometry/fused"}
    samples = []
    tokens = []
    session.declare_subscriber(
        "reckon/**",
        lambda s: samples.append(str(s.key_expr)) if str(s.key_expr) not in own else None,
    )
    session.liveliness().declare_subscriber(
        "reckon/*/@alive", lambda s: tokens.append(str(s.key_expr)), history=True
    )
    fake_token = session.liveliness().declare_token(f"reckon/{args.fake_robot}/@alive")
    payloads = [bytes.fromhex(p) for p in args.payload] + [bytes(n) for n in args.payload_size]
    attachment = bytes.fromhex(args.attachment)
    end = time.time() + args.seconds
    info = 0
    while time.time() < end:
        for key in args.put:
            for payload in payloads:
                session.put(key, payload, attachment=attachment)
        session.put(f"reckon/{args.fake_robot}/odometry/fused", bytes(96), attachment=attachment)
        for reply in session.get("reckon/*/@info", timeout=0.5):
            if reply.ok is not None:
                info += 1
        time.sleep(0.05)
    print(
        json.dumps(
            {
                "peers": len(list(session.info.peers_zid())),
                "robot_samples": len(samples),
                "sample_keys": sorted(set(samples))[:8],
                "info_replies": info,
                "tokens": sorted(set(tokens) - {f"reckon/{args.fake_robot}/@alive"}),
            }
        ),
        flush=True,
    )
    del fake_token
    session.close()


if __name__ == "__main__":
    main()
