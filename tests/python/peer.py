"""A circulation peer written from docs/protocol.md alone, with eclipse-zenoh.

Serves an RCR Windkessel (backward Euler for the capacitor, P = P_c + R_p Q; the paper's
update, docs/method.md "The circulation") on one outlet port.

    python peer.py --listen tcp/127.0.0.1:7447 [--prefix cusp/circulation] [--port aorta]
    python peer.py --connect tcp/127.0.0.1:7447 ...   # the solver listens (cusp run --listen)
"""
import argparse
import json
import sys
import threading
import time

import zenoh

PROTOCOL = "cusp-cosim/1"


class Rcr:
    def __init__(self, r_p=83.6698, c=1.67055e-3, r_d=1287.646, p0=94.0 * 1333.22368):
        self.r_p, self.c, self.r_d, self.p0 = r_p, c, r_d, p0
        self.p_c = p0

    def initialize(self):
        self.p_c = self.p0
        return self.p_c

    def advance(self, dt_s, q):
        a = self.c / dt_s
        self.p_c = (a * self.p_c + q) / (a + 1.0 / self.r_d)
        return self.p_c + self.r_p * q


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--listen")
    ap.add_argument("--connect")
    ap.add_argument("--prefix", default="cusp/circulation")
    ap.add_argument("--port", default="aorta")
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    if not (args.listen or args.connect):
        ap.error("give --listen or --connect (a tcp/127.0.0.1:<port> endpoint)")
    conf.insert_json5("listen/endpoints", json.dumps([args.listen] if args.listen else []))
    conf.insert_json5("connect/endpoints", json.dumps([args.connect] if args.connect else []))

    model = Rcr()
    state = {"n": None, "t": None}
    done = threading.Event()
    port = args.port

    def error(code, message, **extra):
        d = {"type": "error", "code": code, "message": message}
        d.update(extra)
        return d

    def handle(msg):
        kind = msg.get("type")
        if kind == "hello":
            if msg.get("protocol") != PROTOCOL:
                return error("protocol_mismatch", f"this peer speaks {PROTOCOL}")
            return {"type": "announce", "protocol": PROTOCOL, "model": "python_rcr",
                    "ports": [{"name": port, "kind": "outlet"}],
                    "step": state["n"] or 0, "t_ns": state["t"]}
        if kind == "initialize":
            t0 = msg["t0_ns"]
            p = model.initialize()
            state["n"], state["t"] = 0, t0
            return {"type": "pressures", "step": 0, "t_ns": t0, "pressures": {port: p}}
        if kind == "step":
            if state["n"] is None:
                return error("not_initialized", "step before initialize")
            if msg["step"] != state["n"] + 1:
                return error("wrong_step", f"expected step {state['n'] + 1}", expected_step=state["n"] + 1)
            if msg["t_ns"] != state["t"]:
                return error("wrong_time", "t_ns is not the current time", expected_step=state["n"] + 1, expected_t_ns=state["t"])
            flows = msg["flows"]
            unknown = [k for k in flows if k != port]
            if unknown:
                return error("unknown_port", f"unknown port {unknown[0]}", valid_ports=[port])
            if port not in flows:
                return error("missing_port", f"port {port} missing", valid_ports=[port])
            if msg["dt_ns"] <= 0:
                return error("bad_value", "dt_ns must be positive")
            p = model.advance(msg["dt_ns"] * 1e-9, flows[port])
            state["n"] += 1
            state["t"] += msg["dt_ns"]
            return {"type": "pressures", "step": state["n"], "t_ns": state["t"], "pressures": {port: p},
                    "observables": {"P_c": model.p_c}}
        if kind == "save":
            if state["n"] is None:
                return error("not_initialized", "save before initialize")
            return {"type": "saved", "snapshot": {"model": "python_rcr", "t_ns": state["t"], "step": state["n"],
                                                   "values": [model.p_c]}}
        if kind == "restore":
            snap = msg["snapshot"]
            if snap.get("model") != "python_rcr" or len(snap.get("values", [])) != 1:
                return error("bad_snapshot", "not a snapshot of python_rcr")
            model.p_c = snap["values"][0]
            state["n"], state["t"] = snap["step"], snap["t_ns"]
            return {"type": "restored", "step": state["n"], "t_ns": state["t"]}
        if kind == "shutdown":
            done.set()
            return {"type": "bye"}
        return error("malformed", f"unsupported request type {kind!r}")

    with zenoh.open(conf) as session:
        queryable = session.declare_queryable(f"{args.prefix}/rpc")
        token = session.liveliness().declare_token(f"{args.prefix}/alive/circulation")

        def on_solver(sample):
            if sample.kind == zenoh.SampleKind.DELETE:
                done.set()

        sub = session.liveliness().declare_subscriber(f"{args.prefix}/alive/solver", on_solver)
        print("peer ready", flush=True)
        while not done.is_set():
            query = queryable.try_recv()
            if query is None:
                time.sleep(0.0002)
                continue
            try:
                msg = json.loads(query.payload.to_bytes()) if query.payload is not None else {}
                reply = handle(msg)
            except (ValueError, KeyError, TypeError) as e:
                reply = error("malformed", f"{type(e).__name__}: {e}")
            query.reply(query.key_expr, json.dumps(reply))
        time.sleep(0.1)
        del sub, token, queryable
    return 0


if __name__ == "__main__":
    sys.exit(main())
