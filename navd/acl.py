"""Roles on the bus: zenoh's access_control for the daemon's session, built from [bus.acl] and topics.py.

Theory of operation
-------------------
Zenoh enforces an ACL only on the node that holds it, and only on traffic that crosses that node's
transports; a session's own puts reach its own subscribers untouched. So the daemon's session holds
it and is the meeting point: every other process (simulator, navctl, remote drivers) connects to
the daemon's listen endpoint as a client and reaches the robot's keys only through it. With
``default_permission: deny`` everything below is an allow-list:

- every role may *read*: declare subscribers and liveliness subscribers, send queries, on the
  robot's keys (``navd/<robot>/**``); the daemon delivers puts, replies and its declarations back;
- a role may *put* only the topics whose ``writers`` (navd/topics.py) name it: devices scan, odom,
  device status and truth; operators goal, cancel and estop; the estop role estop alone; and the
  daemon tells a client about its subscribers only on those keys, so a publisher without the right
  sees no match (navctl says so instead of waiting);
- devices may also declare liveliness tokens (the simulator's ``alive/sim``);
- nobody outside may put the daemon's own topics (cmd_vel, path, state, ...; ``DAEMON_OWN``).

A user is named by a zenoh usrpwd user name (``transport/auth/usrpwd``) or, with mTLS, by the
common name of its certificate; a name may hold several roles. Pure: returns plain data.
"""

from __future__ import annotations

from navd import topics as T

ROLES = ("operators", "estop", "viewers", "devices")         # [bus.acl] keys, each with a `<role>_cn` twin
ROLE = {"operators": "operator", "estop": "estop", "viewers": "viewer", "devices": "device"}  # topics.writers

# Topics being added elsewhere at the same time, daemon-own by default: named here so the rules and
# the test cover them before they reach topics.py (an absent name costs nothing).
PENDING_DAEMON_OWN = ("goal_result",)

READ = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
DELIVER = ["put", "delete", "reply", "query", "declare_queryable", "liveliness_token",
           "declare_liveliness_subscriber", "liveliness_query"]


def daemon_own(robot: str) -> list[str]:
    """Keys only the daemon's own session may put."""
    names = [t.name for t in T.ALL if not t.writers]
    names += [n for n in PENDING_DAEMON_OWN if n not in T.BY_NAME]
    return [f"{T.PREFIX}/{robot}/{n}" for n in names]


def writable(role: str, robot: str) -> list[str]:
    """Keys a role may put from outside the daemon."""
    return [t.key(robot) for t in T.ALL if ROLE[role] in t.writers]


def access_control(robot: str, names: dict[str, list[str]], cns: dict[str, list[str]]) -> dict:
    """zenoh's ``access_control`` object: `names[role]` are usrpwd user names, `cns[role]`
    certificate common names, for each role in ROLES."""
    everything = f"{T.PREFIX}/{robot}/**"
    rules = [
        {"id": "read", "permission": "allow", "flows": ["ingress"], "messages": READ, "key_exprs": [everything]},
        {"id": "deliver", "permission": "allow", "flows": ["egress"], "messages": DELIVER,
         "key_exprs": [everything]},
    ]
    subjects: list[dict] = []
    policies: list[dict] = []
    for role in ROLES:
        ids = []
        if names.get(role):
            subjects.append({"id": role, "usernames": sorted(set(names[role]))})
            ids.append(role)
        if cns.get(role):
            subjects.append({"id": f"{role}_cn", "cert_common_names": sorted(set(cns[role]))})
            ids.append(f"{role}_cn")
        if not ids:
            continue
        mine = ["read", "deliver"]
        keys = writable(role, robot)
        if keys:
            rules.append({"id": f"put-{role}", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                          "key_exprs": keys})
            rules.append({"id": f"offer-{role}", "permission": "allow", "flows": ["egress"],
                          "messages": ["declare_subscriber"], "key_exprs": keys})
            mine += [f"put-{role}", f"offer-{role}"]
        if role == "devices":
            rules.append({"id": "alive-devices", "permission": "allow", "flows": ["ingress"],
                          "messages": ["liveliness_token"], "key_exprs": [T.alive_pattern(robot)]})
            # but not the daemon's own nodes' tokens: a device holding alive/daemon would look like
            # the daemon to every monitor, before it starts or after it stops
            rules.append({"id": "alive-daemon-own", "permission": "deny", "flows": ["ingress"],
                          "messages": ["liveliness_token"],
                          "key_exprs": [T.alive_key(robot, n) for n in T.DAEMON_NODES]})
            mine += ["alive-devices", "alive-daemon-own"]
        policies.append({"rules": mine, "subjects": ids})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def parse_users(text: str) -> tuple[dict[str, str], list[str]]:
    """A zenoh usrpwd dictionary (one ``user:password`` per line, blank lines allowed; zenoh refuses
    the whole file for any other line, comments too) -> ({user: password}, [problems, each naming its line])."""
    users: dict[str, str] = {}
    problems: list[str] = []
    for n, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s:
            continue
        user, sep, pwd = s.partition(":")
        if not sep or not user or not pwd:
            problems.append(f"line {n}: expected user:password")
        elif user in users:
            problems.append(f"line {n}: user {user!r} given twice")
        else:
            users[user] = pwd
    return users, problems
