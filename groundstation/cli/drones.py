"""``aeroresq gs drones``: every drone's heartbeat and health, as the base station sees it.

``--fleet fleet.json`` asks every SD of a fleet file directly (``ServiceDrone.Heartbeat``);
``--base-station HOST:PORT`` reads the base station's registry (``BaseStation.ListPeers``):
every CD and SD that registered, with the health its last renewal carried.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from missions.cliutil import positive_float
from missions.errors import AeroResQError, InputError
from missions.proto import aeroresq_pb2 as pb


def poll_sds(
    targets: dict[str, str], *, tls: Any = None, timeout_s: float = 5.0
) -> list[dict[str, Any]]:
    """One ``ServiceDrone.Heartbeat`` per SD; a row per drone (``error`` when it did not answer)."""
    # deferred: loads grpc only when needed
    import grpc

    # deferred: loads cryptography, grpc only when needed
    from missions.proto import aeroresq_pb2_grpc as pbg
    from missions.proto.rpc import make_channel

    rows = []
    for sd, target in sorted(targets.items()):
        ch = make_channel(target, tls=tls)
        try:
            r = pbg.ServiceDroneStub(ch).Heartbeat(
                pb.SdHeartbeatRequest(sender_id="bs", seq=1, t_wall_s=time.time()),
                timeout=timeout_s,
            )
            h = r.health
            rows.append(
                {
                    "sd_id": sd,
                    "target": target,
                    "frames": int(r.frames),
                    "requests_sent": int(r.requests_sent),
                    "position": [r.position.lat_deg, r.position.lon_deg]
                    if r.HasField("position")
                    else None,
                    "health": None
                    if not r.HasField("health")
                    else {
                        "ok": h.ok,
                        "checks": [
                            {"name": c.name, "status": c.status, "detail": c.detail}
                            for c in h.checks
                        ],
                    },
                }
            )
        except grpc.RpcError as exc:
            rows.append(
                {"sd_id": sd, "target": target, "error": f"{exc.code().name}: {exc.details()}"}
            )
        finally:
            ch.close()
    return rows


def _health_dict(h: Any) -> dict[str, Any]:
    return {
        "ok": h.ok,
        "checks": [{"name": c.name, "status": c.status, "detail": c.detail} for c in h.checks],
    }


def poll_registry(target: str, *, tls: Any = None, timeout_s: float = 5.0) -> list[dict[str, Any]]:
    """The base station's registry: a row per live entry (CDs first), with its health."""
    # deferred: loads cryptography, grpc only when needed
    import grpc

    from missions.proto import aeroresq_pb2_grpc as pbg
    from missions.proto.rpc import make_channel

    ch = make_channel(target, tls=tls)
    try:
        reply = pbg.BaseStationStub(ch).ListPeers(
            pb.ListPeersRequest(requester_id="bs"), timeout=timeout_s
        )
    except grpc.RpcError as exc:
        raise InputError(
            f"base station {target}: no registry answer: {exc.code().name}: {exc.details()}"
        ) from exc
    finally:
        ch.close()
    return [
        {
            "drone_id": e.drone_id,
            "role": e.role,
            "target": e.address,
            "cert_identity": e.cert_identity,
            "expires_in_s": round(e.expires_in_s, 1),
            "position": [e.position.lat_deg, e.position.lon_deg]
            if e.HasField("position")
            else None,
            "health": _health_dict(e.health) if e.HasField("health") else None,
        }
        for e in sorted(reply.peers, key=lambda e: (e.role != "cd", e.drone_id))
    ]


def _health_text(row: dict[str, Any]) -> str:
    if "error" in row:
        return f"NO ANSWER ({row['error']})"
    h = row["health"]
    if h is None:
        return "no health reported"
    bad = [f"{c['name']}: {c['detail']}" for c in h["checks"] if c["status"] == "fail"]
    warn = [c["name"] for c in h["checks"] if c["status"] == "warn"]
    return ("OK" if h["ok"] else "FAIL " + "; ".join(bad)) + (
        f" (warn: {', '.join(warn)})" if warn else ""
    )


def cmd_drones(args: argparse.Namespace) -> int:
    try:
        p = Path(args.fleet)
        try:
            fleet = json.loads(p.read_text())
            sds = {str(k): str(v) for k, v in (fleet.get("sds") or {}).items()}
        except (OSError, ValueError, AttributeError) as exc:
            raise InputError(
                f'{p}: expected JSON {{"cds": {{...}}, "sds": {{id: HOST:PORT}}}}: {exc}'
            ) from exc
        tls = None
        if args.certs:
            # deferred: loads cryptography, grpc only when needed
            from missions.proto.rpc import FleetTLS

            tls = FleetTLS.load(args.certs, "bs")
        rows = poll_sds(sds, tls=tls, timeout_s=args.timeout_s)
    except AeroResQError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        for r in rows:
            frames = r.get("frames", "-")
            print(f"{r['sd_id']:>6}  {r['target']:<21} frames {frames!s:>6}  {_health_text(r)}")
    return 0 if all("error" not in r and (r["health"] or {}).get("ok", True) for r in rows) else 1


def cmd_registry(args: argparse.Namespace) -> int:
    """``gs drones --base-station``: the registry's drones, CDs first."""
    try:
        tls = None
        if args.certs:
            # deferred: loads cryptography, grpc only when needed
            from missions.proto.rpc import FleetTLS

            tls = FleetTLS.load(args.certs, "bs")
        rows = poll_registry(args.base_station, tls=tls, timeout_s=args.timeout_s)
    except AeroResQError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(rows, indent=1))
    elif not rows:
        print(f"no drone is registered with {args.base_station}")
    else:
        for r in rows:
            print(
                f"{r['role']:>2} {r['drone_id']:>6}  {r['target']:<21} "
                f"renew in {r['expires_in_s']:>5.1f} s  {_health_text(r)}"
            )
    return 0 if all((r["health"] or {}).get("ok", True) for r in rows) else 1


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "drones",
        help="every drone's heartbeat and health (the SDs of a fleet file, or the registry)",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--fleet",
        help='JSON {"sds": {id: HOST:PORT}} (the emulation writes OUT/fleet.json): ask each SD',
    )
    src.add_argument(
        "--base-station",
        metavar="HOST:PORT",
        help="read the base station's drone registry: every CD and SD registered, with health",
    )
    p.add_argument("--certs", default=None, help="fleet certificate folder (mTLS, as 'bs')")
    p.add_argument("--timeout-s", type=positive_float, default=5.0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=lambda a: cmd_registry(a) if a.base_station else cmd_drones(a))
