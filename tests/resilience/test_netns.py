"""The network-fault tools on their own (tests/resilience/netns.py, delayline.py): a namespace's
link, the delay line, the loss and partition rules, and that nothing is left behind. Real
namespaces, veth, nft and TUN devices; TCP round trips from inside the namespace are the measure.
A few seconds each; skipped unless root (fails instead with ``SKYRING_REQUIRE_NETNS=1``)."""

from __future__ import annotations

import json
import socket
import statistics
import sys

import pytest

from tests.resilience.delayline import TunDelayLine, delay_line, netem_available
from tests.resilience.netns import NetHost, net_hosts, run, tcp_rtts_s

pytestmark = [pytest.mark.timeout(120)]

DELAY_S = 0.05


def _connects(host: NetHost, port: int, timeout_s: float) -> bool:
    """Whether a TCP connect from inside the namespace to the root side's ``port`` succeeds."""
    probe = (
        "import socket, sys\n"
        "try:\n"
        f"    socket.create_connection(({host.root_ip!r}, {port}), timeout={timeout_s}).close(); print('yes')\n"
        "except OSError:\n"
        "    print('no')\n"
    )
    return host.exec([sys.executable, "-c", probe], timeout_s=timeout_s + 10).strip() == "yes"


def test_a_namespace_reaches_the_root_side_over_its_veth_and_is_gone_afterwards() -> None:
    with net_hosts("t") as hosts:
        h = hosts["t"]
        rtts = tcp_rtts_s(h, 5)
        assert max(rtts) < 0.05, rtts  # a veth on one machine: well under a millisecond, unloaded
        assert h.name in run(["ip", "netns", "list"])
    assert h.name not in run(["ip", "netns", "list"])
    assert not any(link["ifname"] == h.root_if for link in json.loads(run(["ip", "-j", "link"])))


def test_the_tun_delay_line_holds_each_packet_its_delay_each_way_and_gives_the_link_back() -> None:
    with net_hosts("d") as hosts:
        h = hosts["d"]
        line = TunDelayLine(h, DELAY_S)
        line.start()
        try:
            delayed = tcp_rtts_s(h, 10)
        finally:
            line.stop()
        after = tcp_rtts_s(h, 5)
        figures = line.figures()
        assert min(delayed) >= 2 * DELAY_S * 0.98, delayed  # held DELAY_S one way and DELAY_S back
        assert statistics.median(delayed) < 2 * DELAY_S + 0.1, delayed
        assert max(after) < 0.05, after  # routed over the veth again
        relayed = figures["relayed"]
        assert isinstance(relayed, dict) and relayed["to_router"] >= 10 and relayed["to_host"] >= 10, figures
        assert figures["dropped_queue_full"] == 0 and figures["write_errors"] == 0, figures
        assert not any(link["ifname"] == line.root_tun for link in json.loads(run(["ip", "-j", "link"])))


def test_delay_line_is_netem_where_the_kernel_has_it_else_the_tun_relay() -> None:
    with net_hosts("n") as hosts:
        h = hosts["n"]
        line = delay_line(h, DELAY_S)
        assert line.mechanism == ("tc netem" if netem_available(h) else "tun relay"), line.mechanism
        line.start()
        try:
            assert min(tcp_rtts_s(h, 5)) >= 2 * DELAY_S * 0.98
        finally:
            line.stop()


def test_the_loss_rule_drops_about_its_share_and_a_partition_drops_everything_until_healed() -> None:
    with net_hosts("l") as hosts:
        h = hosts["l"]
        h.lose(10)
        tcp_rtts_s(h, 200, timeout_s=90)  # TCP retransmits what the rule drops: every round trip completes
        c = h.fault_counters()
        assert c["seen"] >= 300 and 0.05 <= c["dropped"] / c["seen"] <= 0.16, c
        with socket.create_server((h.root_ip, 0)) as srv:
            port = srv.getsockname()[1]
            h.partition()
            assert not _connects(h, port, 1.0)
            assert h.fault_counters()["dropped"] >= 1
            h.heal()
            assert _connects(h, port, 5.0)
