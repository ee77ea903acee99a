"""RouterWatch: the station's own router link from observations (server.bus.router_link, issue 13)."""

from __future__ import annotations

import math

import pytest

from server.bus.router_link import REJOIN_GRACE_S, RouterWatch


def test_the_rejoin_grace_is_the_agents_slowest_reconnect_period() -> None:
    assert REJOIN_GRACE_S == 1.0  # protocol.zenoh_config.RECONNECT_RETRY period_max_ms = 1000


def test_without_a_required_router_every_observation_is_ignored_and_the_link_is_ok() -> None:
    w = RouterWatch(required=False, now_mono_s=10.0)
    assert w.observe(False, 11.0) is False
    s = w.state
    assert (s.linked, s.hearing, s.losses) == (True, True, 0)
    assert s.check(20.0) == "ok" and w.deaf_since_mono_s is None


def test_a_lost_router_is_deaf_since_the_last_observation_that_saw_it() -> None:
    w = RouterWatch(required=True, now_mono_s=0.0, rejoin_grace_s=1.0)
    assert w.observe(True, 5.0) is False
    assert w.observe(True, 5.1) is False
    assert w.observe(False, 5.2) is False
    s = w.state
    assert (s.linked, s.hearing, s.losses) == (False, False, 1)
    assert w.deaf_since_mono_s == 5.1  # the last sign it worked, not when the loss was noticed
    assert s.check(7.7) == "no router for 2.5 s"
    assert s.down_for_s(7.7) == pytest.approx(2.5)
    assert w.observe(False, 6.0) is False and w.state.losses == 1  # one outage, counted once


def test_hearing_returns_one_grace_after_the_link_does_and_the_comeback_is_reported_once() -> None:
    w = RouterWatch(required=True, now_mono_s=0.0, rejoin_grace_s=1.0)
    w.observe(False, 1.0)
    assert w.observe(True, 6.0) is True  # came back: the owner re-reads the tokens
    s = w.state
    assert s.linked and not s.hearing and s.check(6.0) == "ok"
    assert w.deaf_since_mono_s == 6.0  # still deaf in the grace; the registry keeps its first start
    assert w.observe(True, 6.5) is False and not w.state.hearing
    assert w.observe(True, 7.0) is False and w.state.hearing
    assert w.deaf_since_mono_s is None
    assert w.observe(False, 8.0) is False and w.state.losses == 2


def test_a_zero_grace_hears_at_once_and_bad_graces_are_refused() -> None:
    w = RouterWatch(required=True, now_mono_s=0.0, rejoin_grace_s=0.0)
    w.observe(False, 1.0)
    assert w.observe(True, 2.0) is True and w.state.hearing
    for bad in (-0.1, math.nan, math.inf):
        with pytest.raises(ValueError, match="rejoin_grace_s"):
            RouterWatch(required=True, now_mono_s=0.0, rejoin_grace_s=bad)
        with pytest.raises(ValueError, match="delete_hold_s"):
            RouterWatch(required=True, now_mono_s=0.0, delete_hold_s=bad)


def test_unheeded_deletes_are_counted_across_observations() -> None:
    w = RouterWatch(required=True, now_mono_s=0.0)
    w.observe(False, 1.0)
    for _ in range(4):
        w.unheeded()
    w.observe(True, 2.0)
    assert w.state.unheeded_deletes == 4 and w.state.losses == 1


def test_a_held_delete_is_news_once_the_link_stayed_up_for_the_hold_time() -> None:
    w = RouterWatch(required=True, now_mono_s=0.0, delete_hold_s=0.5)
    w.observe(True, 1.0)
    w.hold("uav-2", 1.0)
    w.hold("uav-1", 1.1)
    assert w.confirmed(1.4) == []
    w.observe(True, 1.5)
    assert w.confirmed(1.5) == ["uav-2"]
    assert w.confirmed(1.6) == ["uav-1"]
    assert w.confirmed(5.0) == [] and w.state.unheeded_deletes == 0


def test_a_held_delete_overtaken_by_a_loss_of_the_link_is_dropped_and_counted() -> None:
    w = RouterWatch(required=True, now_mono_s=0.0, delete_hold_s=0.5)
    w.hold("uav-1", 1.0)  # the router was dying while routers_zid() still listed it
    w.hold("uav-2", 1.0)
    w.observe(False, 1.1)
    assert w.confirmed(1.1) == [] and w.state.unheeded_deletes == 2
    w.observe(True, 3.0)
    assert w.confirmed(4.0) == []  # gone for good, not news after the link returns


def test_a_token_that_reappears_voids_its_held_delete() -> None:
    w = RouterWatch(required=True, now_mono_s=0.0, delete_hold_s=0.5)
    w.hold("uav-1", 1.0)
    w.revived("uav-1")
    w.revived("uav-9")  # nothing held: nothing happens
    assert w.confirmed(2.0) == [] and w.state.unheeded_deletes == 0
