"""The studio under use, briefly: clients come and go while prompts (good and bad), pushes and
resets happen; every client keeps receiving frames, nothing raises, memory stays bounded.
(`interagent bench soak --minutes 30 --tabs 5` is the full-length run.)"""

import pytest

from ui.soak import report, soak


def test_the_report_measures_memory_after_the_warm_up_and_its_slope():
    rss = [(float(t), 500.0 + (50.0 if t < 10 else 0.0) + 0.5 * t / 60) for t in range(0, 120)]  # load spike, then a slow creep
    stats = [{"connections": 2, "frames": 300, "seconds": 10.0, "slowest_fps": 12.0}, {"connections": 0, "frames": 0, "seconds": 0.0, "slowest_fps": float("inf")}]
    r = report(rss, stats, ["x"], {"good": 1}, 2.0, 2, 10.0)
    assert r["rss_start_mb"] == pytest.approx(500.0 + 0.5 * 20 / 60, abs=0.05) and r["rss_peak_mb"] == pytest.approx(550.0, abs=0.2)
    assert r["rss_peak_after_warmup_mb"] == pytest.approx(500.0 + 0.5 * 119 / 60, abs=0.05)  # the load spike is the warm-up's
    assert r["rss_slope_mb_per_min"] == pytest.approx(0.5, abs=0.01)
    assert r["clients"][0]["fps"] == 30.0 and r["clients"][1]["slowest_fps"] is None
    assert not r["every_client_received"] and r["error_count"] == 1


@pytest.mark.slow
def test_a_short_soak_with_three_clients(tiny_variants):
    from test_studio_page import HandClips

    r = soak(minutes=0.5, tabs=3, every_s=2.0, threads=1, variants=tiny_variants, source=HandClips(), log=lambda *a: None)
    assert r["errors"] == [] and r["every_client_received"], r
    assert sum(r["actions"].values()) >= 10 and r["actions"]["bad"] >= 1
    assert all(c["connections"] >= 1 and c["slowest_fps"] > 0 for c in r["clients"])
    assert r["rss_peak_after_warmup_mb"] - r["rss_start_mb"] < 300  # an episode of at most a minute, no leak on top (loading is the warm-up's)


def test_a_wire_client_is_a_tab_to_the_server_and_its_leaving_frees_memory():
    import time

    import viser

    from ui import memory
    from ui.bench import free_port
    from ui.wire import WireClient

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    left = []
    server.on_client_disconnect(lambda client: left.append(memory.release()))
    try:
        server.scene.add_frame("/x")
        with WireClient(server.get_port()) as c:
            deadline = time.monotonic() + 10
            while not server.get_clients() and time.monotonic() < deadline:
                time.sleep(0.05)
            assert len(server.get_clients()) == 1 and c.ws.recv(timeout=5)  # its camera made it a connected client; the scene came
        deadline = time.monotonic() + 10
        while not left and time.monotonic() < deadline:
            time.sleep(0.05)
        assert left == [True] and not server.get_clients()  # glibc: the allocator was asked to give memory back
    finally:
        server.stop()
