"""Who may connect (docs/telemetry.md "Security"): the example configs of examples/zenoh/
for TLS, user/password and access control, run on loopback through ``rig.bus.open_session``
with certificates made here by the openssl CLI; the default session's exposure; and that
nothing read from a file or the bus is ever executed.

Negative checks give a shut-out node a bounded window (2 s) while the legitimate side keeps
publishing, and assert that nothing crossed; positive checks wait at most 5 s."""

from __future__ import annotations

import ast
import contextlib
import errno
import fcntl
import io
import os
import re
import shutil
import socket
import struct
import subprocess
import time
import tokenize
from pathlib import Path

import pytest
import zenoh

from rig import bus

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples" / "zenoh"
NEGATIVE_WINDOW_S = 2.0
POSITIVE_WAIT_S = 5.0


# ---------------------------------------------------------------------------------------
# helpers

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _until(cond, timeout: float = POSITIVE_WAIT_S) -> bool:
    t = time.monotonic() + timeout
    while time.monotonic() < t and not cond():
        time.sleep(0.02)
    return cond()


def _render(example: str, dest: Path, subs: dict[str, str]) -> Path:
    """A tmp copy of an example config with ports and paths substituted; every text to
    replace must be in the example (so the test follows the file, not a copy of it)."""
    text = (EXAMPLES / example).read_text()
    for old, new in subs.items():
        assert old in text, f"{example} no longer contains {old!r}"
        text = text.replace(old, new)
    dest.write_text(text)
    return dest


class Collector:
    """Payloads received on a key expression, in arrival order."""

    def __init__(self, session, key_expr: str = "rig/**"):
        self.items: list[tuple[str, bytes]] = []
        self._sub = session.declare_subscriber(
            key_expr, lambda s: self.items.append((str(s.key_expr), s.payload.to_bytes())))

    def payloads(self) -> list[bytes]:
        return [p for _, p in self.items]

    def has(self, payload: bytes) -> bool:
        return payload in self.payloads()


@pytest.fixture
def sessions():
    """Open sessions through bus.open_session; closed in reverse order (clients first)."""
    opened = []

    def open_(cfg):
        s = bus.open_session(cfg)
        opened.append(s)
        return s

    yield open_
    for s in reversed(opened):
        with contextlib.suppress(Exception):
            s.close()


def _publish_through(pub_session, sub: Collector, payload: bytes, key="rig/x/sensor/a",
                     also: tuple[Collector, ...] = ()) -> bool:
    """A reliable BLOCK publisher (as the rig's data) that waits for a subscriber, then
    puts until the payload arrives at ``sub`` and every one of ``also`` (bounded): a
    subscription declared just before may reach the router after the first one has."""
    pub = bus.data_publisher(pub_session, key, "rig.v1.SampleBlock")
    try:
        bus.wait_for_subscribers(pub, POSITIVE_WAIT_S)
        t_end = time.monotonic() + POSITIVE_WAIT_S
        while time.monotonic() < t_end:
            pub.put(payload)
            if _until(lambda: all(c.has(payload) for c in (sub, *also)), 0.25):
                return True
        return False
    finally:
        pub.undeclare()


def _shut_out(cfg: Path, legit_pub, legit_sub: Collector, key="rig/x/sensor/a") -> str:
    """Try to join with ``cfg``. Either zenoh refuses the session (BusError), or the session
    opens and then, for the whole window, the intruder's puts must not reach ``legit_sub``
    and the legitimate puts must not reach the intruder. Returns which of the two happened."""
    try:
        s = bus.open_session(cfg)
    except bus.BusError as e:
        return f"refused: {e}"
    try:
        spy = Collector(s, "rig/**")
        t_end = time.monotonic() + NEGATIVE_WINDOW_S
        i = 0
        while time.monotonic() < t_end:
            s.put(key, b"intruder-%d" % i)
            legit_pub.put(b"legit-%d" % i)
            i += 1
            time.sleep(0.1)
        leaked = [p for p in legit_sub.payloads() if p.startswith(b"intruder")]
        assert leaked == [], f"{cfg.name}: intruder's puts arrived: {leaked[:3]}"
        assert spy.items == [], f"{cfg.name}: intruder received {spy.items[:3]}"
        return "silent"
    finally:
        s.close()


# ---------------------------------------------------------------------------------------
# certificates, made here with the openssl CLI

def _openssl(cwd: Path, *args: str) -> None:
    r = subprocess.run(["openssl", *args], cwd=cwd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, f"openssl {' '.join(args[:2])}: {r.stderr.strip()[-300:]}"


def _make_ca(d: Path, name: str) -> None:
    _openssl(d, "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
             "-nodes", "-days", "2", "-subj", f"/CN={name}", "-keyout", f"{name}.key",
             "-out", f"{name}.pem", "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign")


def _make_leaf(d: Path, name: str, ca: str, usage: str, san: str | None = None) -> None:
    _openssl(d, "req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-subj", f"/CN={name}", "-keyout", f"{name}.key", "-out", f"{name}.csr")
    ext = ["basicConstraints=critical,CA:FALSE", "keyUsage=critical,digitalSignature",
           f"extendedKeyUsage={usage}"] + ([f"subjectAltName={san}"] if san else [])
    (d / f"{name}.ext").write_text("\n".join(ext) + "\n")
    _openssl(d, "x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key",
             "-set_serial", "0x" + os.urandom(8).hex(), "-days", "2", "-out", f"{name}.pem",
             "-extfile", f"{name}.ext")


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Path:
    """ca (the rig's CA) signs: router (server, SAN 127.0.0.1/localhost), rig and recorder
    (clients, CN = node). rogue_ca signs intruder (a client cert from somebody else's CA)."""
    if shutil.which("openssl") is None:
        pytest.skip("the openssl command is not installed: cannot make test certificates")
    d = tmp_path_factory.mktemp("pki")
    _make_ca(d, "ca")
    _make_leaf(d, "router", "ca", "serverAuth", "IP:127.0.0.1,DNS:localhost")
    _make_leaf(d, "rig", "ca", "clientAuth")
    _make_leaf(d, "recorder", "ca", "clientAuth")
    _make_ca(d, "rogue_ca")
    _make_leaf(d, "intruder", "rogue_ca", "clientAuth")
    for k in d.glob("*.key"):
        k.chmod(0o600)
    return d


# ---------------------------------------------------------------------------------------
# (a) TLS

def _tls_router(tmp: Path, pki: Path, port: int, mtls: bool = True) -> Path:
    subs = {"tls/0.0.0.0:7447": f"tls/127.0.0.1:{port}",
            '"certs/ca.pem"': f'"{pki}/ca.pem"',
            '"certs/router.pem"': f'"{pki}/router.pem"',
            '"certs/router.key"': f'"{pki}/router.key"'}
    if not mtls:
        subs["enable_mtls: true"] = "enable_mtls: false"
        subs["close_link_on_expiration: true"] = "close_link_on_expiration: false"
    return _render("tls_router.json5", tmp / f"tls_router_{port}_{mtls}.json5", subs)


def _tls_client(tmp: Path, pki: Path, port: int, node: str | None, *, ca: str | None = "ca",
                name: str, endpoint: str | None = None) -> Path:
    """tls_client.json5 for ``node``'s certificate (None: no client certificate), trusting
    ``ca`` (None: no root_ca_certificate, i.e. zenoh's default WebPKI roots)."""
    subs = {"tls/hostA:7447": endpoint or f"tls/127.0.0.1:{port}"}
    subs['root_ca_certificate: "certs/ca.pem",'] = (
        f'root_ca_certificate: "{pki}/{ca}.pem",' if ca else "")
    if node:
        subs['"certs/node.pem"'] = f'"{pki}/{node}.pem"'
        subs['"certs/node.key"'] = f'"{pki}/{node}.key"'
    else:   # a client that offers no certificate
        subs["enable_mtls: true"] = "enable_mtls: false"
        subs['connect_certificate: "certs/node.pem",'] = ""
        subs['connect_private_key: "certs/node.key",'] = ""
    if endpoint and endpoint.startswith("tcp/"):
        subs['protocols: ["tls"]'] = 'protocols: ["tcp", "tls"]'
    return _render("tls_client.json5", tmp / f"tls_client_{name}.json5", subs)


def test_mutual_tls_exchanges_data_and_shuts_out_everyone_else(tmp_path, pki, sessions):
    port = _free_port()
    sessions(_tls_router(tmp_path, pki, port))
    rig = sessions(_tls_client(tmp_path, pki, port, "rig", name="rig"))
    rec = sessions(_tls_client(tmp_path, pki, port, "recorder", name="recorder"))
    sub = Collector(rec)
    assert _publish_through(rig, sub, b"block-0"), "no data over mutual TLS"
    assert all(ln.dst.startswith("tls/") for ln in rig.info.links()), \
        [ln.dst for ln in rig.info.links()]

    legit = bus.data_publisher(rig, "rig/x/sensor/a", "rig.v1.SampleBlock")
    outcomes = {
        # trusts the default WebPKI roots, not our CA: cannot verify the router
        "no CA": _tls_client(tmp_path, pki, port, "recorder", ca=None, name="noca"),
        # trusts a CA that did not sign the router's certificate
        "other CA": _tls_client(tmp_path, pki, port, "recorder", ca="rogue_ca", name="otherca"),
        # trusts the router but has no client certificate (mTLS)
        "no client cert": _tls_client(tmp_path, pki, port, None, name="nocert"),
        # a client certificate signed by somebody else's CA
        "foreign client cert": _tls_client(tmp_path, pki, port, "intruder", name="intruder"),
        # plain tcp to the TLS port
        "plain tcp": _tls_client(tmp_path, pki, port, None, name="tcp",
                                 endpoint=f"tcp/127.0.0.1:{port}"),
    }
    for what, cfg in outcomes.items():
        outcomes[what] = _shut_out(cfg, legit, sub)
    legit.undeclare()
    assert all(o.startswith(("refused", "silent")) for o in outcomes.values()), outcomes
    # the legitimate link still works after all that
    assert _publish_through(rig, sub, b"block-after")


def test_server_only_tls_works_without_client_certificates(tmp_path, pki, sessions):
    """enable_mtls: false (the router's comment): encryption and router identity only."""
    port = _free_port()
    sessions(_tls_router(tmp_path, pki, port, mtls=False))
    rig = sessions(_tls_client(tmp_path, pki, port, None, name="rig_nocert"))
    rec = sessions(_tls_client(tmp_path, pki, port, None, name="rec_nocert"))
    sub = Collector(rec)
    assert _publish_through(rig, sub, b"block-0")
    legit = bus.data_publisher(rig, "rig/x/sensor/a", "rig.v1.SampleBlock")
    # still: a client that cannot verify the router's certificate does not get in
    o = _shut_out(_tls_client(tmp_path, pki, port, None, ca=None, name="noca_srv"), legit, sub)
    legit.undeclare()
    assert o.startswith(("refused", "silent"))


# ---------------------------------------------------------------------------------------
# (b) user / password

def _credentials(tmp: Path) -> Path:
    p = tmp / "credentials.txt"
    shutil.copy(EXAMPLES / "credentials.example.txt", p)
    p.chmod(0o600)
    return p


def _auth_router(tmp: Path, port: int, example="auth_router.json5") -> Path:
    return _render(example, tmp / f"router_{port}.json5",
                   {"tcp/0.0.0.0:7447": f"tcp/127.0.0.1:{port}",
                    '"credentials.txt"': f'"{_credentials(tmp)}"'})


def _auth_client(tmp: Path, port: int, user: str, password: str | None = None) -> Path:
    """auth_client_rig.json5 for user rig, auth_client_recorder.json5 edited for others."""
    base = "rig" if user == "rig" else "recorder"
    subs = {"tcp/hostA:7447": f"tcp/127.0.0.1:{port}"}
    if user != base:
        subs[f'user: "{base}"'] = f'user: "{user}"'
    if password is not None or user != base:
        subs[f'password: "change-me-{base}"'] = f'password: "{password or "change-me-" + user}"'
    return _render(f"auth_client_{base}.json5", tmp / f"client_{user}_{password}.json5", subs)


def test_user_password_admits_the_right_password_only(tmp_path, sessions):
    port = _free_port()
    sessions(_auth_router(tmp_path, port))
    rig = sessions(_auth_client(tmp_path, port, "rig"))
    rec = sessions(_auth_client(tmp_path, port, "recorder"))
    sub = Collector(rec)
    assert _publish_through(rig, sub, b"block-0"), "no data with the right password"

    plain = _render("client.json5", tmp_path / "plain.json5",
                    {"tcp/hostA:7447": f"tcp/127.0.0.1:{port}"})
    legit = bus.data_publisher(rig, "rig/x/sensor/a", "rig.v1.SampleBlock")
    outcomes = {
        "wrong password": _auth_client(tmp_path, port, "recorder", "wrong-password"),
        "another user's password": _auth_client(tmp_path, port, "rig", "change-me-recorder"),
        "unknown user": _auth_client(tmp_path, port, "mallory", "change-me-rig"),
        "no credentials": plain,
    }
    for what, cfg in outcomes.items():
        outcomes[what] = _shut_out(cfg, legit, sub)
    legit.undeclare()
    assert all(o.startswith(("refused", "silent")) for o in outcomes.values()), outcomes
    assert _publish_through(rig, sub, b"block-after")


# ---------------------------------------------------------------------------------------
# (c) access control

def test_acl_only_the_rig_publishes_sensor_data(tmp_path, sessions):
    port = _free_port()
    sessions(_auth_router(tmp_path, port, "acl_router.json5"))
    rig = sessions(_auth_client(tmp_path, port, "rig"))
    rec = sessions(_auth_client(tmp_path, port, "recorder"))
    viewer = sessions(_auth_client(tmp_path, port, "viewer"))
    diag = sessions(_auth_client(tmp_path, port, "diagnostics"))
    at_rec, at_viewer, at_rig = Collector(rec), Collector(viewer), Collector(rig)

    # the rig's data reaches both subscribers: others may subscribe
    assert _publish_through(rig, at_rec, b"rig-0", also=(at_viewer,)), "viewer may subscribe to the rig's data"
    # diagnostics may publish its reports (the path from a non-rig node works)
    assert _publish_through(diag, at_rec, b"diag-0", key="rig/x/diag/disk1_v", also=(at_viewer,))

    # others' puts on the rig's sensor key are dropped at the router, while the rig's go on
    pubs = {n: bus.data_publisher(s, "rig/x/sensor/a", "rig.v1.SampleBlock")
            for n, s in (("rig", rig), ("recorder", rec), ("viewer", viewer), ("diagnostics", diag))}
    t_end = time.monotonic() + NEGATIVE_WINDOW_S
    i = 0
    while time.monotonic() < t_end:
        for n, p in pubs.items():
            p.put(b"%s-w%d" % (n.encode(), i))
        i += 1
        time.sleep(0.1)
    for p in pubs.values():
        p.undeclare()
    window = {b"rig-w%d" % k for k in range(i)}
    _until(lambda: all(window <= set(col.payloads()) for col in (at_rec, at_viewer)))   # the last puts landed

    def senders(col: Collector, me: str) -> set[str]:
        return {p.split(b"-")[0].decode() for k, p in col.items
                if k == "rig/x/sensor/a" and not p.startswith(me.encode())}

    # (a session's own subscribers see its own puts locally: not the router's business)
    assert senders(at_rec, "recorder") == {"rig"}, at_rec.items[-8:]
    assert senders(at_viewer, "viewer") == {"rig"}, at_viewer.items[-8:]
    assert senders(at_rig, "rig") == set(), at_rig.items[-8:]
    for col in (at_rec, at_viewer):   # every one of the rig's puts in the window arrived
        assert window <= set(col.payloads()), sorted(window - set(col.payloads()))[:5]

    # the meta queryable: only the rig's answer comes back, a forged one is not even routed
    q_rig = bus.serve(rig, "rig/x/meta", lambda: b'{"rig_id": "x"}')
    q_fake = bus.serve(viewer, "rig/x/meta", lambda: b'{"rig_id": "forged"}')
    replies: list[bytes] = []

    def answered() -> bool:                   # asked until the rig's queryable is known to the router
        replies[:] = [r.ok.payload.to_bytes() for r in
                      rec.get("rig/x/meta", consolidation=zenoh.ConsolidationMode.NONE, timeout=2.0)
                      if r.ok is not None]
        return bool(replies)

    _until(answered)
    assert replies == [b'{"rig_id": "x"}'], replies
    q_fake.undeclare()
    q_rig.undeclare()

    # liveliness: the rig's token is seen, a viewer claiming to be rig y's rig node is not
    seen: list[tuple[str, bool]] = []
    w = bus.watch_liveliness(rec, "rig/*/node/*", lambda k, alive: seen.append((k, alive)))
    fake = bus.token(viewer, "rig/y/node/rig")
    real = bus.token(rig, "rig/x/node/rig")
    assert _until(lambda: ("rig/x/node/rig", True) in seen)
    time.sleep(NEGATIVE_WINDOW_S)
    assert ("rig/y/node/rig", True) not in seen, seen
    for t in (real, fake, w):
        t.undeclare()


# ---------------------------------------------------------------------------------------
# every example config: multicast scouting off

@pytest.mark.parametrize("name", sorted(p.name for p in EXAMPLES.glob("*.json5")))
def test_every_example_config_parses_and_keeps_multicast_scouting_off(name):
    c = bus.load_zenoh_config(EXAMPLES / name)
    assert c.get_json("scouting/multicast/enabled") == "false"


# ---------------------------------------------------------------------------------------
# nothing read from a file or the bus is executed, and code is loaded in one place only

SOURCE_DIRS = ("rig", "sim", "sensors", "replay", "bench", "examples", "tests", "tools")
FORBIDDEN_TEXT = [   # searched in code only (comments and string literals removed)
    (r"\b(c|_)?[Pp]ickle\b", "pickle"),
    (r"\bcloudpickle\b|\bdill\b|\bjoblib\b", "pickle-based serializers"),
    (r"\ballow_pickle\s*=\s*(True|1)\b", "allow_pickle=True"),
    (r"(?<![\w.])eval\s*\(", "eval("),
    (r"(?<![\w.])exec\s*\(", "exec("),
    (r"\byaml\s*\.\s*(load|unsafe_load|full_load|load_all)\s*\(", "yaml.load( (unsafe)"),
    (r"\bmarshal\b", "marshal"),
    (r"\bshelve\b", "shelve"),
]
FORBIDDEN_MODULES = {"pickle", "_pickle", "cPickle", "cloudpickle", "dill", "joblib",
                     "marshal", "shelve", "runpy", "imp", "zipimport", "code", "codeop", "ctypes", "cffi"}
# every way of loading code: calls and references by name (bare names for the builtins, so
# that re.compile or a method called exec is not taken for them)
LOADERS = {"exec_module", "import_module", "run_path", "run_module", "spec_from_file_location",
           "spec_from_loader", "module_from_spec", "load_module", "load_source", "reload",
           "SourceLoader", "SourceFileLoader", "SourcelessFileLoader", "ExtensionFileLoader",
           "LoadLibrary", "CDLL", "PyDLL", "dlopen"}
BUILTIN_LOADERS = {"eval", "exec", "compile", "__import__", "execfile"}
# the one sanctioned place: a campaign spec's detector, which the spec names as code
# (rig.campaign.detectors.resolve; rig campaign runs it from the spec's folder tree only, and says so)
SANCTIONED = {("rig/campaign/detectors.py", n) for n in ("import_module", "spec_from_loader", "module_from_spec",
                                                "exec_module", "SourceLoader")}


def _code_loading(rel: str, src: str) -> list[str]:
    """Where ``src`` loads code, besides the sanctioned place: a loader named, a builtin
    that runs text, ``import_module`` of a name that is not a literal, ``np.load`` without
    ``allow_pickle=False``."""
    tree = ast.parse(src)
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)]
    # import_module("rig.commands"): this package's module by its literal name, not a file's
    literal = {id(c.func) for c in calls if c.args and isinstance(c.args[0], ast.Constant)
               and isinstance(c.args[0].value, str)}
    hits = []
    for node in ast.walk(tree):
        name = node.attr if isinstance(node, ast.Attribute) else node.id if isinstance(node, ast.Name) else None
        if name in LOADERS and (rel, name) not in SANCTIONED \
                and not (name == "import_module" and id(node) in literal):
            hits.append(f"{rel}:{node.lineno}: {name}")
        if isinstance(node, ast.Name) and node.id in BUILTIN_LOADERS:
            hits.append(f"{rel}:{node.lineno}: {node.id}")
    for c in calls:
        f = c.func
        if isinstance(f, ast.Attribute) and f.attr == "load" and isinstance(f.value, ast.Name) \
                and f.value.id in ("np", "numpy"):
            if not any(kw.arg == "allow_pickle" and isinstance(kw.value, ast.Constant) and kw.value.value is False
                       for kw in c.keywords):
                hits.append(f"{rel}:{c.lineno}: np.load without allow_pickle=False")
    return hits


def _code_only(src: str) -> str:
    """The source with comments and string literals blanked out (explanations are fine)."""
    out = []
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type in (tokenize.COMMENT, tokenize.STRING):
            continue
        if getattr(tokenize, "FSTRING_MIDDLE", None) == tok.type:
            continue
        out.append(tok.string)
    return " ".join(out)


def _project_sources() -> list[Path]:
    me = Path(__file__).resolve()
    files = [p for d in SOURCE_DIRS for p in sorted((ROOT / d).rglob("*.py"))
             if p.resolve() != me and "_pb2" not in p.name and ".venv" not in p.parts]
    assert len(files) > 10, files   # the scan did look at the project
    return files


def test_nothing_from_files_or_the_bus_is_executed():
    hits = []
    for p in _project_sources():
        src = p.read_text()
        code = _code_only(src)
        for pattern, what in FORBIDDEN_TEXT:
            if re.search(pattern, code):
                hits.append(f"{p.relative_to(ROOT)}: {what}")
        for node in ast.walk(ast.parse(src)):
            mods = []
            if isinstance(node, ast.Import):
                mods = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                mods = [node.module.split(".")[0]]
            elif isinstance(node, ast.Call):
                f = node.func
                name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
                if name in ("eval", "exec", "__import__") and isinstance(f, ast.Name):
                    hits.append(f"{p.relative_to(ROOT)}:{node.lineno}: {name}()")
                for kw in node.keywords:
                    if kw.arg == "allow_pickle" and not (isinstance(kw.value, ast.Constant)
                                                         and kw.value.value is False):
                        hits.append(f"{p.relative_to(ROOT)}:{node.lineno}: allow_pickle not False")
            hits += [f"{p.relative_to(ROOT)}:{node.lineno}: import {m}" for m in mods
                     if m in FORBIDDEN_MODULES]
        hits += _code_loading(str(p.relative_to(ROOT)), src)
    assert hits == [], "\n".join(hits)


def test_code_is_loaded_in_the_sanctioned_place_and_the_scan_sees_every_way():
    sanctioned = _code_loading("rig/campaign/detectors.py", (ROOT / "rig" / "campaign" / "detectors.py").read_text())
    assert sanctioned == []
    assert "exec_module" in (ROOT / "rig" / "campaign" / "detectors.py").read_text()     # the place is still there
    bad = ["importlib.import_module(name)", "spec.loader.exec_module(mod)", "__import__(name)",
           "runpy.run_path(p)", "importlib.util.spec_from_file_location('m', p)", "compile(src, p, 'exec')",
           "exec(code)", "eval(text)", "class L(importlib.abc.SourceLoader): pass", "ctypes.CDLL(p)",
           "importlib.reload(m)", "np.load(p)", "np.load(p, allow_pickle=True)", "numpy.load(p, allow_pickle=x)",
           "m = importlib.util.module_from_spec(s)"]
    fine = ["importlib.import_module('rig.commands')", "re.compile(r'x')", "np.load(p, allow_pickle=False)",
            "self.exec_time = 1", "tomllib.loads(text)", "x = evaluate(y)"]
    for line in bad:
        assert _code_loading("rig/x.py", line + "\n"), line
    for line in fine:
        assert not _code_loading("rig/x.py", line + "\n"), line


def test_the_scan_would_catch_what_it_looks_for():
    """The patterns are not vacuous: each bad line is caught, the explanations are not."""
    bad = ["import pickle", "x = pickle.loads(b)", "import marshal", "import shelve",
           "np.load(f, allow_pickle=True)", "eval(text)", "exec(code)",
           "yaml.load(f)", "from dill import loads"]
    fine = ["# no pickle, no eval(): data is protobuf", "np.load(p, allow_pickle=False)",
            's = "never eval( or exec( what the bus says"', "x = evaluate(y)",
            "self.exec_time = 1", "tomllib.loads(text)"]
    for line in bad:
        assert any(re.search(p, _code_only(line + "\n")) for p, _ in FORBIDDEN_TEXT), line
    for line in fine:
        assert not any(re.search(p, _code_only(line + "\n")) for p, _ in FORBIDDEN_TEXT), line


# ---------------------------------------------------------------------------------------
# the default session: loopback only, multicast scouting off

def _my_sockets() -> set[tuple[str, str, int, str, str]]:
    """(proto, local ip, local port, state, inode) of this process's inet sockets, from
    /proc (zenoh's sockets live in this process: the Python package runs it in-process)."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        with contextlib.suppress(OSError):
            link = os.readlink(f"/proc/self/fd/{fd}")
            if link.startswith("socket:["):
                inodes.add(link[8:-1])
    out = set()
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        with contextlib.suppress(OSError):
            for line in Path(f"/proc/net/{proto}").read_text().splitlines()[1:]:
                f = line.split()
                if f[9] not in inodes:
                    continue
                hexip, hexport = f[1].split(":")
                raw = bytes.fromhex(hexip)
                # /proc prints the address as 32-bit words in host (little-endian) order
                raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
                ip = socket.inet_ntop(socket.AF_INET if len(raw) == 4 else socket.AF_INET6, raw)
                out.add((proto, ip, int(hexport, 16), f[3], f[9]))
    return out


def _non_loopback_ipv4() -> list[str]:
    """This machine's own non-loopback IPv4 addresses (SIOCGIFADDR; nothing is sent)."""
    addrs = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _, name in socket.if_nameindex():
            with contextlib.suppress(OSError):
                req = struct.pack("256s", name.encode()[:15])
                ip = socket.inet_ntoa(fcntl.ioctl(s.fileno(), 0x8915, req)[20:24])
                if not ip.startswith("127."):
                    addrs.append(ip)
    return addrs


def test_socket_scan_sees_sockets():
    """Control for the check below: a UDP and a listening TCP socket opened here are seen."""
    before = _my_sockets()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u, socket.socket() as t:
        u.bind(("127.0.0.1", 0))
        t.bind(("127.0.0.1", 0))
        t.listen()
        new = _my_sockets() - before
        assert ("udp", "127.0.0.1", u.getsockname()[1]) in {x[:3] for x in new}
        assert ("tcp", "127.0.0.1", t.getsockname()[1], "0A") in {x[:4] for x in new}


def test_default_session_listens_on_loopback_only_and_does_not_scout():
    # what bus puts in the config (the Python API does not expose a session's config)
    base = bus.session._base_config()
    assert base.get_json("scouting/multicast/enabled") == "false"
    assert "[::]" in zenoh.Config().get_json("listen/endpoints")  # zenoh's own: every interface

    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    before = _my_sockets()
    first = bus.open_session(endpoint=ep, listen=True)      # listens on ep
    second = bus.open_session(endpoint=ep)     # joins it, listening on 127.0.0.1:<any>
    try:
        assert _until(lambda: len(first.info.peers_zid()) == 1)
        new = _my_sockets() - before
        listening = {(ip, p) for proto, ip, p, st, _ in new if proto.startswith("tcp") and st == "0A"}
        assert ("127.0.0.1", port) in listening, listening
        assert len(listening) == 2 and all(ip == "127.0.0.1" for ip, _ in listening), listening
        # no UDP socket at all: multicast scouting (UDP 7446, group 224.0.0.224) is not running
        udp = {x for x in new if x[0].startswith("udp")}
        assert udp == set(), udp
        # every link of both sessions is loopback tcp
        for s in (first, second):
            for ln in s.info.links():
                assert ln.src.startswith("tcp/127.0.0.1:") and ln.dst.startswith("tcp/127.0.0.1:"), \
                    (ln.src, ln.dst)
        # and from this machine's other addresses the listeners are not there
        for addr in _non_loopback_ipv4():
            for _, p in listening:
                with socket.socket() as c:
                    c.settimeout(2.0)
                    err = c.connect_ex((addr, p))
                    assert err == errno.ECONNREFUSED, f"{addr}:{p} -> {errno.errorcode.get(err, err)}"
    finally:
        second.close()
        first.close()
