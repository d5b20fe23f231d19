"""Who may do what on Zenoh: the roles, their access-control list and the router configuration
(project issue 10, "Zenoh authentication and access control"; threat model docs/security.md).

Every process of a session opens a client session to the session's router with its role's user
name and a password generated for the session (``transport/auth/usrpwd``); the router refuses a
connection with an unknown user or a wrong password, and then filters every message with the ACL
below (``access_control``, default deny). ``ingress`` is what a role may send into the router,
``egress`` what the router may deliver to it.

==========  ===================================================================================
role        may
==========  ===================================================================================
``fsw``     publish ``vfa/fsw/**``; answer queries on ``vfa/fsw/cmd``, ``vfa/fsw/status``,
            ``vfa/fsw/pending`` and ``vfa/fsw/cancel``
``sim``     publish ``vfa/sim/**``
``ground``  query ``vfa/fsw/cmd``, ``vfa/fsw/status``, ``vfa/fsw/pending`` and ``vfa/fsw/cancel``;
            subscribe to ``vfa/**``
``logger``  subscribe to ``vfa/**`` (nothing else: it cannot command, list or cancel commands)
==========  ===================================================================================

Declarations (subscriber, queryable) may flow to every role, so that publishers learn who listens;
they carry no data. The keys are prefixed with the session's namespace (``VFA_ZENOH_NAMESPACE``),
as the router sees them on the wire. Zenoh API: the 1.x ``access_control`` schema (``rules``,
``subjects`` with ``usernames``, ``policies``) and the ``usrpwd`` dictionary file
(``user:password`` per line).
"""

from __future__ import annotations

import json
import secrets
from collections.abc import Mapping
from enum import StrEnum
from typing import Any

from proto.topics import ALL_KEYS, CANCEL_KEY, COMMAND_KEY, KEY_PREFIX, PENDING_KEY, STATUS_KEY


class AccessRole(StrEnum):
    """A Zenoh user of a session (its user name is the role's value)."""

    FSW = "fsw"
    SIM = "sim"
    GROUND = "ground"
    LOGGER = "logger"


ROUTER_USER = "router"
FSW_KEYS = f"{KEY_PREFIX}/fsw/**"
SIM_KEYS = f"{KEY_PREFIX}/sim/**"
# the queries the flight software answers; only the ground role may send them (issue 25, item 4: the
# pending list and cancelling are the ground's, as commanding is; the logger can do neither)
QUERY_KEYS = (COMMAND_KEY, STATUS_KEY, PENDING_KEY, CANCEL_KEY)

# rule id -> (flow, messages, keys)
_RULES: dict[str, tuple[str, tuple[str, ...], tuple[str, ...]]] = {
    "declarations-out": ("egress", ("declare_subscriber", "declare_queryable"), (ALL_KEYS,)),
    "publish-fsw": ("ingress", ("put",), (FSW_KEYS,)),
    "serve-fsw-queries": ("ingress", ("declare_queryable", "reply"), QUERY_KEYS),
    "receive-fsw-queries": ("egress", ("query",), QUERY_KEYS),
    "publish-sim": ("ingress", ("put",), (SIM_KEYS,)),
    "send-fsw-queries": ("ingress", ("query",), QUERY_KEYS),
    "receive-fsw-replies": ("egress", ("reply",), QUERY_KEYS),
    "subscribe": ("ingress", ("declare_subscriber",), (ALL_KEYS,)),
    "receive-data": ("egress", ("put",), (ALL_KEYS,)),
}

ROLE_RULES: dict[AccessRole, tuple[str, ...]] = {
    AccessRole.FSW: ("declarations-out", "publish-fsw", "serve-fsw-queries", "receive-fsw-queries"),
    AccessRole.SIM: ("declarations-out", "publish-sim"),
    AccessRole.GROUND: ("declarations-out", "send-fsw-queries", "receive-fsw-replies", "subscribe", "receive-data"),
    AccessRole.LOGGER: ("declarations-out", "subscribe", "receive-data"),
}


def new_passwords() -> dict[AccessRole, str]:
    """A fresh random password per role (and none shared): 32 hexadecimal digits each."""
    return {role: secrets.token_hex(16) for role in AccessRole}


def access_control(namespace: str | None) -> dict[str, Any]:
    """The router's ``access_control`` section for a session in ``namespace`` (default deny)."""
    prefix = f"{namespace}/" if namespace else ""
    rules = [{"id": rule_id, "permission": "allow", "flows": [flow], "messages": list(messages),
              "key_exprs": [prefix + key for key in keys]} for rule_id, (flow, messages, keys) in _RULES.items()]
    subjects = [{"id": f"role-{role.value}", "usernames": [role.value]} for role in AccessRole]
    policies = [{"id": f"policy-{role.value}", "rules": list(rule_ids), "subjects": [f"role-{role.value}"]}
                for role, rule_ids in ROLE_RULES.items()]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def dictionary_text(passwords: Mapping[AccessRole, str]) -> str:
    """The router's user/password dictionary file (``user:password`` per line)."""
    return "".join(f"{role.value}:{password}\n" for role, password in passwords.items())


def router_config(listen: list[str], namespace: str | None, dictionary_file: str | None,
                  router_password: str | None) -> dict[str, Any]:
    """A Zenoh router configuration (JSON, also valid JSON5 for ``zenohd -c``): listens on ``listen``,
    connects to nothing, no scouting, no REST API, and, with a dictionary, user/password
    authentication and the ACL of ``access_control``. ``dictionary_file`` None: open (``--insecure``)."""
    config: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": listen},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    if dictionary_file is not None:
        config["transport"] = {"auth": {"usrpwd": {"user": ROUTER_USER, "password": router_password or
                                                   secrets.token_hex(16), "dictionary_file": dictionary_file}}}
        config["access_control"] = access_control(namespace)
    return config


def router_config_json(config: Mapping[str, Any]) -> str:
    """``config`` as the text of a configuration file."""
    return json.dumps(config, indent=2) + "\n"
