"""Who may do what on a secured bus: the Zenoh access-control policy, generated from the fleet config.

Pure: a FleetConfig in, Zenoh's ``access_control`` block (plain data) out. On a
secured bus (``zenoh.tls``) every link is mutual TLS, and the remote's
certificate common name is its identity; every session (peer, client or
router) enforces this same policy on what it receives from each remote
(ingress), so a peer mesh needs no trusted middle, and a client through a
router enforces it as well as the router. Default: deny.

    identity            may publish (ingress from it)                         may subscribe to
    <vessel>            its state, status, events and liveliness token;      the fleet's key space
                        the formation if it is the config's leader;
                        refusals (answers to obstacle sources)
    <obstacle source>   its own obstacles (put and delete)                   its refusals; may ask who is alive
    operator            nothing (`usvlink view`)                              the fleet's key space
    router              what it relays (the router enforces on its own       the fleet's key space
                        ingress who sent what)

Everything within the fleet's key space may be sent to any identity (egress);
nothing outside it either way. A process without a certificate from the
fleet's CA gets no link at all.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Optional

from usvlink.bus import keys
from usvlink.config import BUS_OPERATOR as OPERATOR
from usvlink.config import BUS_ROUTER as ROUTER

if TYPE_CHECKING:
    from usvlink.config import FleetConfig

ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


@dataclass(frozen=True)
class Access:
    """What a session on a secured bus needs beside its ZenohConfig: who it is, and the fleet's policy."""

    identity: str
    policy: dict


def access_for(cfg: "FleetConfig", identity: str) -> Optional[Access]:
    """The session's :class:`Access` as ``identity`` on ``cfg``'s bus; None on a plain bus."""
    if cfg.zenoh.tls is None:
        return None
    if identity not in identities(cfg):
        raise ValueError(f"{identity!r} is not an identity of fleet {cfg.fleet!r} ({', '.join(identities(cfg))})")
    return Access(identity, policy(cfg))


def identities(cfg: "FleetConfig") -> list[str]:
    """Every identity that gets a certificate: the vessels, the obstacle sources, the router, the operator."""
    sources = list(cfg.zenoh.tls.obstacle_sources) if cfg.zenoh.tls is not None else []
    return [v.id for v in cfg.vessels] + sources + [ROUTER, OPERATOR]


def _rule(rule_id: str, messages: list[str], key_exprs: list[str], flow: str) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": key_exprs}


def policy(cfg: "FleetConfig") -> dict:
    """Zenoh's ``access_control`` block for ``cfg``'s fleet (the same on every session of the fleet)."""
    fleet = cfg.fleet
    everything = [keys.fleet_selector(fleet)]
    alive = [keys.alive_selector(fleet)]
    leader = cfg.vessels[0].id
    rules = [_rule("send", ALL_MESSAGES, everything, "egress"),
             _rule("read", ["declare_subscriber"], everything, "ingress"),
             _rule("watch", ["declare_liveliness_subscriber", "liveliness_query"], alive, "ingress"),
             _rule("relay", ALL_MESSAGES, everything, "ingress")]
    subjects = [{"id": name, "cert_common_names": [name]} for name in identities(cfg)]
    policies = [{"rules": ["send"], "subjects": [s["id"] for s in subjects]},
                {"rules": ["read", "watch"], "subjects": [v.id for v in cfg.vessels] + [OPERATOR]},
                {"rules": ["relay"], "subjects": [ROUTER]}]
    for v in cfg.vessels:
        rules += [_rule(f"publish {v.id}", ["put"], keys.vessel_publications(fleet, v.id, leader), "ingress"),
                  _rule(f"token {v.id}", ["liveliness_token"], [keys.alive_key(fleet, v.id)], "ingress")]
        policies.append({"rules": [f"publish {v.id}", f"token {v.id}"], "subjects": [v.id]})
    for s in cfg.zenoh.tls.obstacle_sources if cfg.zenoh.tls is not None else ():
        mine = f"{keys.fleet_prefix(fleet)}/obstacles/{s}/*"
        rules += [_rule(f"obstacles {s}", ["put", "delete"], [mine], "ingress"),
                  _rule(f"refusals {s}", ["declare_subscriber"], [f"{keys.fleet_prefix(fleet)}/refusals/{s}/*"],
                        "ingress")]
        policies.append({"rules": [f"obstacles {s}", f"refusals {s}", "watch"], "subjects": [s]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}
