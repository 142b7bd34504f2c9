"""recorder.bridge: loopback defaults, explicit endpoints, config files, one-line errors."""

import json
import threading

import pytest

from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.session import (
    DEFAULT_ENDPOINT,
    ZenohOptions,
    build_config,
    loopback_endpoint,
    open_session,
    zenoh_reason,
)
from teleop_aog.utils.ports import free_port


def _get(config, key):
    return json.loads(config.get_json(key))


def test_defaults_are_loopback_peer_without_scouting():
    sub = build_config(ZenohOptions(), listen_default=True)
    pub = build_config(ZenohOptions(), listen_default=False)
    for config in (sub, pub):
        assert _get(config, "mode") == "peer"
        assert _get(config, "scouting/multicast/enabled") is False
        assert _get(config, "scouting/gossip/enabled") is False
    assert _get(sub, "listen/endpoints") == [DEFAULT_ENDPOINT] == ["tcp/127.0.0.1:7447"]
    assert _get(sub, "connect/endpoints") == []
    assert _get(pub, "connect/endpoints") == [DEFAULT_ENDPOINT]
    assert _get(pub, "listen/endpoints") == []


def test_explicit_endpoints_replace_the_defaults():
    config = build_config(ZenohOptions(connect=("tcp/127.0.0.1:1234",), listen=("tcp/127.0.0.1:0",)),
                          listen_default=True)
    assert _get(config, "connect/endpoints") == ["tcp/127.0.0.1:1234"]
    assert _get(config, "listen/endpoints") == ["tcp/127.0.0.1:0"]


def _roundtrip(sub_options, pub_options):
    """Open both sides, put one sample once the publisher matches, return what arrived."""
    import zenoh

    got, arrived = [], threading.Event()
    sub_session = open_session(sub_options, listen_default=True)
    pub_session = open_session(pub_options, listen_default=False)
    try:
        def on_sample(sample):
            got.append(sample.payload.to_bytes())
            arrived.set()

        sub = sub_session.declare_subscriber("teleop/**", on_sample)
        matched = threading.Event()
        pub = pub_session.declare_publisher("teleop/t/head/pose", congestion_control=zenoh.CongestionControl.BLOCK)
        listener = pub.declare_matching_listener(lambda status: status.matching and matched.set())
        if pub.matching_status.matching:
            matched.set()
        assert matched.wait(10), "publisher never matched the subscriber"
        pub.put(b'{"x": 1}')
        assert arrived.wait(10)
        listener.undeclare()
        sub.undeclare()
        return got
    finally:
        pub_session.close()
        sub_session.close()


def test_two_sessions_talk_over_loopback():
    endpoint = loopback_endpoint(free_port())
    assert _roundtrip(ZenohOptions(listen=(endpoint,)), ZenohOptions(connect=(endpoint,))) == [b'{"x": 1}']


def test_config_file_is_loaded_and_flags_apply_on_top(tmp_path):
    endpoint = loopback_endpoint(free_port())
    conf = tmp_path / "zenoh.json5"
    conf.write_text("""{
      // a user's own file: loopback too, but written by hand
      mode: "peer",
      scouting: { multicast: { enabled: false }, gossip: { enabled: false } },
      listen: { endpoints: ["%s"] },
    }""" % endpoint)
    options = ZenohOptions(config_file=conf)
    assert _get(build_config(options, listen_default=True), "listen/endpoints") == [endpoint]
    assert _get(build_config(ZenohOptions(config_file=conf, listen=("tcp/127.0.0.1:0",)), listen_default=True),
                "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _roundtrip(options, ZenohOptions(connect=(endpoint,))) == [b'{"x": 1}']


@pytest.mark.parametrize(
    ("options", "expected"),
    [
        (ZenohOptions(listen=("bogus",)), "--listen bogus: Endpoints must be of the form"),
        (ZenohOptions(connect=("tcp/127.0.0.1:notaport",)), "--connect tcp/127.0.0.1:notaport: expected tcp/<host>:<port>"),
        (ZenohOptions(listen=("udp/127.0.0.1:99999",)), "--listen udp/127.0.0.1:99999: expected udp/<host>:<port>"),
    ],
)
def test_bad_endpoints_are_one_line_recorder_errors(options, expected):
    with pytest.raises(RecorderError) as err:
        open_session(options, listen_default=True)
    assert expected in str(err.value)
    assert "\n" not in str(err.value) and ".rs:" not in str(err.value)


def test_port_in_use_names_the_endpoint():
    endpoint = loopback_endpoint(free_port())
    first = open_session(ZenohOptions(listen=(endpoint,)), listen_default=True)
    try:
        with pytest.raises(RecorderError, match=f"listen {endpoint}: cannot open zenoh session: .*Address already in use"):
            open_session(ZenohOptions(listen=(endpoint,)), listen_default=True)
    finally:
        first.close()


def test_bad_config_files(tmp_path):
    missing = tmp_path / "missing.json5"
    with pytest.raises(RecorderError, match=f"^{missing}: zenoh config file not found$"):
        open_session(ZenohOptions(config_file=missing), listen_default=True)
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: ")
    with pytest.raises(RecorderError, match=f"^{broken}: not a valid zenoh config: line:column 1:9: expected"):
        build_config(ZenohOptions(config_file=broken), listen_default=True)
    wrong = tmp_path / "wrong.json5"
    wrong.write_text('{ listen: { endpoints: 5 } }')
    with pytest.raises(RecorderError, match=f"^{wrong}: not a valid zenoh config: invalid type"):
        build_config(ZenohOptions(config_file=wrong), listen_default=True)


def test_zenoh_reason_strips_rust_locations():
    text = 'Json5Err(Message { msg: "Endpoints must be of the form x: bogus at /root/a/b.rs:615.", location: None }) at /x/y.rs:1.'
    assert zenoh_reason(Exception(text)) == "Endpoints must be of the form x: bogus"


@pytest.mark.parametrize("verb", [["record", "--listen", "nope"], ["stream", "missing.mcap"],
                                  ["record", "--zenoh-config", "missing.json5"]])
def test_verbs_turn_bad_zenoh_input_into_exit_2(tmp_path, monkeypatch, teleop, verb):
    monkeypatch.chdir(tmp_path)
    res = teleop.main(*verb, "--quiet", *(["--out", tmp_path] if verb[0] == "record" else []))
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"teleop {verb[0]}: "), res.stderr


@pytest.mark.parametrize("flag,endpoint", [("listen", "tcp/0.0.0.0:7447"), ("connect", "tcp/10.0.0.5:7447"),
                                           ("listen", "udp/192.168.1.2:7447"), ("connect", "ws/[fe80::1]:80")])
def test_plain_endpoints_beyond_loopback_need_tls_or_insecure(flag, endpoint):
    with pytest.raises(RecorderError, match="beyond loopback zenoh must be encrypted and authenticated: use tls/"):
        build_config(ZenohOptions(**{flag: (endpoint,)}), listen_default=True)
    allowed = build_config(ZenohOptions(**{flag: (endpoint,)}, insecure=True), listen_default=True)  # with a warning
    assert endpoint in _get(allowed, f"{flag}/endpoints")
    from teleop_aog.recorder.session import insecure_warning

    assert "neither encrypted nor authenticated" in insecure_warning(ZenohOptions(**{flag: (endpoint,)}, insecure=True))


def test_loopback_needs_no_tls():
    for endpoint in ("tcp/127.0.0.1:7447", "tcp/127.9.9.9:1", "tcp/localhost:7447", "tcp/[::1]:7447"):
        config = build_config(ZenohOptions(listen=(endpoint,)), listen_default=True)
        assert _get(config, "listen/endpoints") == [endpoint]


def test_tls_endpoints_use_the_named_certificate_with_mutual_tls(tmp_path):
    from teleop_aog.recorder.certs import make_certificates

    with pytest.raises(RecorderError, match="ca.pem: no such file .*teleop certs --dir .* --names rig"):
        build_config(ZenohOptions(connect=("tls/10.0.0.5:7447",), certs_dir=tmp_path, tls_name="rig"), listen_default=False)
    make_certificates(tmp_path, ("rig",), ("10.0.0.5",))
    config = build_config(ZenohOptions(connect=("tls/10.0.0.5:7447",), certs_dir=tmp_path, tls_name="rig"),
                          listen_default=False)
    assert _get(config, "transport/link/tls/enable_mtls") is True
    assert _get(config, "transport/link/tls/connect_certificate") == str(tmp_path / "rig.pem")
    assert _get(config, "transport/link/tls/root_ca_certificate") == str(tmp_path / "ca.pem")


def test_clients_listen_nowhere_and_routers_take_the_mode():
    client = build_config(ZenohOptions(mode="client"), listen_default=True)
    assert _get(client, "mode") == "client" and _get(client, "listen/endpoints") == []
    assert _get(client, "connect/endpoints") == [DEFAULT_ENDPOINT]
    assert _get(build_config(ZenohOptions(), listen_default=True, mode="router"), "mode") == "router"


def test_certificates_are_made_once_and_signed_by_the_ca(tmp_path):
    from cryptography import x509

    from teleop_aog.recorder.certs import fingerprint, make_certificates

    first = make_certificates(tmp_path, ("rig", "router"), ("10.77.0.2", "router.lab"))
    assert {p.name for p in first.written} == {"ca.pem", "ca.key", "rig.pem", "rig.key", "router.pem", "router.key"}
    assert (tmp_path / "rig.key").stat().st_mode & 0o777 == 0o600
    ca = x509.load_pem_x509_certificate((tmp_path / "ca.pem").read_bytes())
    rig = x509.load_pem_x509_certificate((tmp_path / "rig.pem").read_bytes())
    rig.verify_directly_issued_by(ca)
    names = rig.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "router.lab" in names.get_values_for_type(x509.DNSName)
    assert [str(ip) for ip in names.get_values_for_type(x509.IPAddress)] == ["127.0.0.1", "10.77.0.2"]
    before = fingerprint(tmp_path / "ca.pem")
    again = make_certificates(tmp_path, ("rig", "recorder2"))
    assert {p.name for p in again.written} == {"recorder2.pem", "recorder2.key"} and fingerprint(tmp_path / "ca.pem") == before
    x509.load_pem_x509_certificate((tmp_path / "recorder2.pem").read_bytes()).verify_directly_issued_by(ca)
    with pytest.raises(RecorderError, match="--names 'ca'"):
        make_certificates(tmp_path, ("ca",))


def test_the_ca_signs_only_certificates_and_each_party_authenticates_both_ways(tmp_path):
    from cryptography import x509
    from cryptography.x509.oid import ExtendedKeyUsageOID

    from teleop_aog.recorder.certs import make_certificates

    make_certificates(tmp_path, ("robot",), days=30)
    ca = x509.load_pem_x509_certificate((tmp_path / "ca.pem").read_bytes())
    robot = x509.load_pem_x509_certificate((tmp_path / "robot.pem").read_bytes())
    assert ca.issuer == ca.subject and ca.subject.rfc4514_string() == "CN=teleop-aog CA,O=teleop-aog"
    constraints = ca.extensions.get_extension_for_class(x509.BasicConstraints)
    assert constraints.critical and constraints.value.ca and constraints.value.path_length == 0
    usage = ca.extensions.get_extension_for_class(x509.KeyUsage).value
    assert usage.key_cert_sign and usage.crl_sign and usage.digital_signature and not usage.key_encipherment
    assert robot.issuer == ca.subject and robot.subject.rfc4514_string() == "CN=robot,O=teleop-aog"
    assert not robot.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert list(robot.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value) == [
        ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
    names = robot.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert names.get_values_for_type(x509.DNSName) == ["robot", "localhost"]
    assert all((c.not_valid_after_utc - c.not_valid_before_utc).days == 30 for c in (ca, robot))
