"""Who may call what: fleet roles in certificates and the RPC role table.

A fleet certificate (``aeroresq gs certs init``) names its holder's role in the
subject's organizational unit (``OU=cd``, ``OU=sd`` or ``OU=bs``) and its id in
the common name (``CN=cd0``). Under mutual TLS every call is checked against
:data:`ROLE_TABLE`: the caller's role must be listed for the method, and the
message's identity field (``SubmitRequest.s_id``, ``Heartbeat.sender_id``, ...)
must be the caller's own id (an empty one is filled in with it). Anything else
is ``PERMISSION_DENIED``. A method missing from the table is refused to all.

Without TLS there is no identity: every field is what the sender says it is
(see docs/security.md, "Plaintext mode").
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass

from cryptography import x509
from cryptography.x509.oid import NameOID

ROLES = ("cd", "sd", "bs")
ROLE_NAMES = {"cd": "coordinator drone", "sd": "service drone", "bs": "base station"}

_PKG = "/aeroresq.v1."


@dataclass(frozen=True)
class Rule:
    """Roles allowed to call a method, and the request field that must be the caller's id."""

    roles: frozenset[str]
    id_field: str | None = None


def _rule(roles: str, id_field: str | None = None) -> Rule:
    return Rule(frozenset(roles.split(",")), id_field)


# method -> who may call it. Kept in step with docs/security.md ("Role table").
ROLE_TABLE: Mapping[str, Rule] = {
    f"{_PKG}Coordinator/SubmitRequest": _rule("sd", "s_id"),
    # The base station is the fleet's witness: it beats and is beaten, and hands its
    # fallback requests over with the same ownership move (docs/resilience.md).
    f"{_PKG}Coordinator/Heartbeat": _rule("cd,bs", "sender_id"),
    f"{_PKG}Coordinator/Reassign": _rule("cd,bs", "issued_by"),
    f"{_PKG}Coordinator/GetRequest": _rule("cd,bs"),
    f"{_PKG}Coordinator/ListRequests": _rule("cd,bs"),
    f"{_PKG}Coordinator/UpdatePerimeter": _rule("bs"),
    f"{_PKG}Coordinator/AddSafeZone": _rule("bs"),  # the live map (the base station)
    # CDs beat their SDs; the base station beats them to re-plan over a new perimeter (gs serve).
    f"{_PKG}ServiceDrone/Heartbeat": _rule("cd,bs", "sender_id"),
    f"{_PKG}ServiceDrone/AssignMission": _rule("bs"),
    f"{_PKG}BaseStation/ReportFire": _rule("sd", "sd_id"),
    # An SD reports itself when its autopilot takes over (the service checks it is itself).
    f"{_PKG}BaseStation/ReportLostDrone": _rule("cd,sd", "reported_by"),
    f"{_PKG}BaseStation/HoverPlan": _rule("cd", "requested_by"),
    f"{_PKG}BaseStation/NoEscapeRoute": _rule("cd", "c_id"),
    # Fallback intake: an SD that no CD answers submits to the base station.
    f"{_PKG}BaseStation/SubmitRequest": _rule("sd", "s_id"),
    # The drone registry: a drone registers only itself; drones and operators read it.
    f"{_PKG}BaseStation/Register": _rule("cd,sd", "drone_id"),
    f"{_PKG}BaseStation/ListPeers": _rule("cd,sd,bs", "requester_id"),
}


@dataclass(frozen=True)
class Caller:
    """A peer as its fleet certificate names it."""

    role: str  # "" when the certificate names none
    id: str


@functools.lru_cache(maxsize=256)
def caller_from_pem(pem: bytes) -> Caller:
    """Role (``OU``) and id (``CN``) of a PEM certificate."""
    cert = x509.load_pem_x509_certificate(pem)
    ou = cert.subject.get_attributes_for_oid(NameOID.ORGANIZATIONAL_UNIT_NAME)
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return Caller(role=str(ou[0].value) if ou else "", id=str(cn[0].value) if cn else "")


def check_call(method: str, caller: Caller, request: object) -> str | None:
    """Why ``caller`` may not make this call (None: allowed; fills an empty id field)."""
    rule = ROLE_TABLE.get(method)
    who = f"{caller.role or 'no role'} {caller.id!r}"
    if rule is None:
        return f"{method} is not in the role table: refused to every caller"
    if caller.role not in ROLES:
        return (
            f"the certificate of {caller.id!r} names no fleet role (OU=cd/sd/bs): "
            "reissue it with `aeroresq gs certs init`"
        )
    if caller.role not in rule.roles:
        allowed = " or ".join(ROLE_NAMES[r] for r in sorted(rule.roles))
        return f"{who} may not call {method.rsplit('/', 1)[-1]} (only a {allowed} may)"
    if rule.id_field is not None:
        claimed = getattr(request, rule.id_field, None)
        if claimed == "":
            setattr(request, rule.id_field, caller.id)
        elif claimed != caller.id:
            return f"{rule.id_field} {claimed!r} is not the caller's certificate id {caller.id!r}"
    return None
