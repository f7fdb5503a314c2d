"""Who may join the fleet's Zenoh and what each may say there (docs/security.md).

* **Identities.** Every service of the compose file has its own Zenoh user (a swap slot
  shares its service's: ``controller_b`` is ``controller``), and so do the launcher, the
  router (for router-to-router links) and two tools: ``observer`` (subscribes to and
  queries everything that does not move the car, puts nothing) and ``admin`` (everything:
  ``limitrace status``, ``swap``, ``replay``, the tests). :func:`ensure_secrets` generates a
  password per identity into a git-ignored folder (``deploy/secrets``), one
  ``zenoh_{identity}`` file each holding ``identity:password``, and the router's dictionary
  ``zenoh_users``. compose hands each container its own file as a secret; ``limitrace up``
  points each child at the folder, and each process reads its own identity's file.
* **Access control.** :func:`access_control` turns DESIGN §4's topic table
  (:data:`schemas.topics.TOPICS`: producer and consumers of every key) into the router's
  ``access_control`` section, default deny: a service may put only what it produces,
  declare only the queryables it answers, and subscribe to or query only what it consumes.
  So only the dashboard puts ``safety/request``, only controller slots put
  ``control/command``, only the sim_bridge puts ``sensors/*`` and ``sim/*``.
* **TLS.** :func:`ensure_tls` makes a CA and the router's certificate (for the names the
  router is reached by); clients trust the CA (``LIMITRACE_ZENOH_CA``).
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import secrets
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas import EVERY_SERVICE, PREFIX, TOPICS
from services.runtime.zenoh_bus import credentials_file, identity_credentials

from .compose import REPO, Fleet

__all__ = [
    "ADMIN",
    "DEFAULT_SECRETS",
    "LAUNCHER",
    "OBSERVER",
    "READ_ALL",
    "ROUTER",
    "TlsFiles",
    "access_control",
    "admitted",
    "credentials_file",
    "ensure_secrets",
    "ensure_tls",
    "fleet_identities",
    "identity_credentials",
    "prepare_secrets",
    "router_config",
    "tool_credentials",
    "tool_settings",
    "users_file",
]

DEFAULT_SECRETS = REPO / "deploy" / "secrets"
LAUNCHER, ROUTER, OBSERVER, ADMIN = "launcher", "router", "observer", "admin"
#: identities that read every sample of the car (and query what does not move it); the
#: launcher watches a swapped-in instance's outputs before it makes it active
READ_ALL = ("recorder", "foxglove", OBSERVER, LAUNCHER)
#: per kind of grant: the messages that enter the router from the identity, and those the
#: router passes to it
_GRANTS = {
    "pub": (["put", "liveliness_token"],
            ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]),
    "answer": (["declare_queryable", "reply"], ["query"]),
    "sub": (["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
            ["put", "liveliness_token", "reply"]),
    "ask": (["query"], ["reply", "declare_queryable"]),
}  # fmt: skip
_ALL = sorted({m for pair in _GRANTS.values() for side in pair for m in side} | {"delete"})


def fleet_identities(fleet: Fleet) -> tuple[str, ...]:
    """Every identity of ``fleet``: its services (slots as their service), the launcher,
    the router and the two tools."""
    services = sorted({s.swaps for s in fleet.services})
    return (*services, LAUNCHER, ROUTER, OBSERVER, ADMIN)


def users_file(folder: str | Path) -> Path:
    """The router's dictionary: one ``identity:password`` line per identity."""
    return Path(folder) / "zenoh_users"


def _write_private(path: Path, text: str) -> None:
    """Write ``text`` readable by the owner only, atomically (a reader never sees half)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(text)
    os.replace(tmp, path)


def ensure_secrets(folder: str | Path, identities: Iterable[str]) -> Path:
    """A password per identity in ``folder`` (made 0700): existing ones are kept, missing
    ones generated; the router's dictionary is rewritten from them. Returns ``folder``."""
    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True, mode=0o700)
    lines = []
    for name in identities:
        if not name or ":" in name or any(c.isspace() for c in name):
            raise ValueError(f"bad identity name {name!r}")
        path = credentials_file(root, name)
        if not path.is_file():
            _write_private(path, f"{name}:{secrets.token_urlsafe(24)}\n")
        lines.append(path.read_text(encoding="utf-8").strip())
    _write_private(users_file(root), "\n".join(lines) + "\n")
    return root


def tool_credentials(*identities: str, env: Mapping[str, str] | None = None) -> list[str]:
    """The credentials a tool (``limitrace status``, ``swap``, ``echo``, ``replay``) tries, in
    order: each of ``identities`` (default admin) as :func:`identity_credentials` finds it
    (``LIMITRACE_ZENOH_CREDENTIALS``, or the secrets folder: a container holds only its own
    service's), then as the folder ``limitrace up`` generates (``deploy/secrets``) holds
    it, then none (a router without authentication refuses a session that brings
    credentials)."""
    found: list[str] = []
    for identity in identities or (ADMIN,):
        try:
            path = identity_credentials(identity, env)
        except FileNotFoundError:
            path = ""
        local = credentials_file(DEFAULT_SECRETS, identity)
        found += [p for p in (path, str(local) if local.is_file() else "") if p]
    return [*dict.fromkeys(found), ""]


def admitted(settings: Any, *identities: str) -> Any:
    """``settings`` (:class:`~services.runtime.ZenohSettings`) with the first of
    :func:`tool_credentials` (of ``identities``) that the router admits: how a tool, a test
    or a bench joins a fleet of ``limitrace up``, or an open router. zenoh.ZError if none is
    admitted (or no router answers), with the last refusal."""
    import dataclasses

    import zenoh

    from services.runtime.zenoh_bus import zenoh_config

    error: Exception | None = None
    for credentials in tool_credentials(*identities):
        candidate = dataclasses.replace(settings, credentials=credentials)
        try:
            zenoh.open(zenoh_config(candidate)).close()
        except zenoh.ZError as exc:
            error = exc
            continue
        return candidate
    assert error is not None
    raise error


def tool_settings(args: Any, *identities: str) -> Any:
    """:func:`admitted` settings for a tool's fleet options ``args``."""
    from services.runtime.run import zenoh_settings_from_args

    return admitted(zenoh_settings_from_args(args, credentials=""), *identities)


def _keys(car: str, names: Iterable[str]) -> list[str]:
    return sorted({f"{PREFIX}/{car}/{n}" for n in names})


def _rule(rid: str, messages: list[str], flow: str, keys: Sequence[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "messages": messages,
        "flows": [flow],
        "permission": "allow",
        "key_exprs": list(keys),
    }


def access_control(car: str, services: Sequence[str]) -> dict[str, Any]:
    """The router's ``access_control`` section for ``car`` and the fleet's identities
    ``services`` (as :func:`fleet_identities` names them), from the topic table. Default
    deny. Per identity: what it publishes (and its liveliness token) may enter the router
    from it, and the subscriptions to it may reach it; the same for the queryables it
    answers and the queries to them; the topics it consumes it may subscribe to, and their
    samples may reach it; the queryables it uses it may query, and their replies may reach
    it. Every identity also reads the fleet's own plane (health, active instances,
    liveliness), as ``limitrace health`` does."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    harmless = [t.name for t in TOPICS.values() if t.kind == "query" and not t.control]
    for identity in services:
        subjects.append({"id": identity, "usernames": [identity]})
        if identity == ADMIN:
            rules.append({"id": ADMIN, "messages": _ALL, "flows": ["ingress", "egress"],
                          "permission": "allow", "key_exprs": [f"{PREFIX}/**"]})  # fmt: skip
            policies.append({"id": ADMIN, "rules": [ADMIN], "subjects": [ADMIN]})
            continue
        grants: dict[str, set[str]] = {k: set() for k in _GRANTS}
        grants["sub"].update(("fleet/health/*", "fleet/active/*", "fleet/alive/**"))
        if identity not in (OBSERVER, ROUTER):
            grants["pub"].add(f"fleet/alive/{identity}/**")
        for t in TOPICS.values():
            name = t.name.replace("{service}", identity)
            if t.producer == identity or (t.producer == EVERY_SERVICE and identity != OBSERVER):
                grants["pub" if t.kind == "pub" else "answer"].add(name)
            if identity in t.consumers or EVERY_SERVICE in t.consumers:
                grants["sub" if t.kind == "pub" else "ask"].add(t.name.replace("{service}", "*"))
        if identity in READ_ALL:
            grants["sub"].add("**")
            grants["ask"].update(harmless)
        if identity == LAUNCHER:  # a swap nominates the new instance of any service
            grants["pub"].add("fleet/active/*")
        if identity == ROUTER:  # a meshed router relays everything, and says nothing itself
            grants = {k: {"**"} for k in _GRANTS}
        ids = []
        for kind, names in grants.items():
            keys = _keys(car, names)
            if not keys:
                continue
            for flow, messages in zip(("ingress", "egress"), _GRANTS[kind], strict=True):
                rid = f"{identity}-{kind}-{flow}"
                rules.append(_rule(rid, messages, flow, keys))
                ids.append(rid)
        policies.append({"id": identity, "rules": ids, "subjects": [identity]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(
    car: str,
    identities: Sequence[str],
    *,
    users: str,
    listen: Sequence[str] = ("tcp/0.0.0.0:7447",),
    credentials: str = "",
) -> dict[str, Any]:
    """A ``zenohd`` configuration (JSON, which is JSON5): a router on ``listen`` that admits
    the users of the dictionary ``users`` (a path as the router sees it) and applies
    :func:`access_control`. ``credentials``: the file of its own, for the links it opens to
    other routers."""
    from services.runtime.zenoh_bus import ZenohSettings, config_document

    settings = ZenohSettings(
        mode="router",
        listen=tuple(listen),
        credentials=credentials,
        users_file=users,
        access_control=access_control(car, identities),
    )
    return config_document(settings)


def prepare_secrets(fleet: Fleet, folder: str | Path, car: str) -> Path:
    """Everything the fleet's authentication needs in ``folder`` (``limitrace secrets``, and
    ``limitrace up`` before it starts anything): the identities' credentials and the
    router's dictionary (:func:`ensure_secrets`), and compose's router configuration
    ``zenoh_router_config`` with the paths its container sees."""
    import json

    # the identities of this fleet, and of any other compose file run with this folder: one
    # folder serves them all (an identity's rules come from the topic table, not the fleet)
    present = {p.name.removeprefix("zenoh_") for p in Path(folder).glob("zenoh_*")}
    present -= {"users", "router_config"}
    identities = (*fleet_identities(fleet), *sorted(present - set(fleet_identities(fleet))))
    root = ensure_secrets(folder, identities)
    conf = router_config(
        car,
        identities,
        users="/run/secrets/zenoh_users",
        credentials=str(credentials_file(root, ROUTER)),
    )
    _write_private(root / "zenoh_router_config", json.dumps(conf, indent=1) + "\n")
    return root


@dataclass(frozen=True)
class TlsFiles:
    ca: Path  # the CA certificate clients trust
    key: Path  # the router's private key
    cert: Path  # the router's certificate, signed by the CA


def ensure_tls(folder: str | Path, hosts: Sequence[str] = ("localhost", "router")) -> TlsFiles:
    """A CA and a router certificate for ``hosts`` (DNS names, or IP addresses; 127.0.0.1
    always) in ``folder``, made once and kept (``tls_ca.pem``, ``tls_router_key.pem``,
    ``tls_router.pem``). The CA's key is not kept: another certificate means a new CA."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    root = Path(folder)
    files = TlsFiles(root / "tls_ca.pem", root / "tls_router_key.pem", root / "tls_router.pem")
    if all(p.is_file() for p in (files.ca, files.key, files.cert)):
        return files
    root.mkdir(parents=True, exist_ok=True, mode=0o700)
    now = datetime.datetime.now(datetime.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "limitrace fleet CA")])
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=3650))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    key = ec.generate_private_key(ec.SECP256R1())
    names: list[x509.GeneralName] = [x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ROUTER)]))
        .issuer_name(ca_name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=825))
        .add_extension(x509.SubjectAlternativeName(names), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    pem = serialization.Encoding.PEM
    _write_private(
        files.key,
        key.private_bytes(
            pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        ).decode(),
    )
    _write_private(files.cert, cert.public_bytes(pem).decode())
    _write_private(files.ca, ca.public_bytes(pem).decode())
    return files
