"""Issue 18, the core loop a first-time user ran into: each test here failed before its fix.

Expectations come from the checkpoint files and the server's own rollouts at test time, never from
today's numbers, so they hold when the fixtures are retrained.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

import pytest
from e2e_helpers import CCDST, LANDER, Server, click_point, own_dots, point_position, result

pytestmark = pytest.mark.e2e


def open_explore(page: Any, query: str = f"?checkpoint={CCDST}") -> None:
    page.goto(f"/{query}")
    page.wait_for_function("() => Number(document.getElementById('front-plots').dataset.frontPoints) > 0")


def number(text: str) -> float:
    """A number as the page writes it (real minus sign, thousands commas)."""
    return float(text.replace("−", "-").replace(",", "").replace("±", ""))


def tolerance(points: list[dict[str, Any]], k: int, value: float) -> float:
    """The page's "same outcome" tolerance: 1% of the objective's spread on the front."""
    values = [p["achieved_return"][k] for p in points]
    return 0.01 * max(max(values) - min(values), abs(value), 1e-6)


def dominated(points: list[dict[str, Any]]) -> list[bool]:
    """Which points another point dominates (at least as good everywhere, better somewhere)."""
    returns = [p["achieved_return"] for p in points]
    return [
        any(
            all(o >= v for o, v in zip(other, mine, strict=True))
            and any(o > v for o, v in zip(other, mine, strict=True))
            for other in returns
        )
        for mine in returns
    ]


def type_command(page: Any, desired: list[float], horizon: int, seed: str = "0") -> None:
    for k, value in enumerate(desired):
        page.fill(f"#return-{k}", str(value))
    page.fill("#horizon", str(horizon))
    page.fill("#seed", seed)


# ----------------------------------------------------------------------------- 1. a dot is an outcome
def test_a_clicked_dot_is_judged_against_the_dot_not_its_command(page: Any, server: Server) -> None:
    api = server.get(f"/api/checkpoints/{CCDST}/front")
    points = api["points"]
    open_explore(page)
    page.select_option("#speed", "max")
    index = max(own_dots(points), key=lambda i: points[i]["desired_horizon"])
    point = points[index]
    click_point(page, point_position(page, "front-plot", index))
    shown = result(page)
    node = page.locator("#result")
    assert node.get_attribute("data-compared") == "point"
    assert json.loads(node.get_attribute("data-reference")) == pytest.approx(point["achieved_return"])
    # Reproduced exactly when the server's own rollout of that command lands on the dot.
    body = {"desired_return": point["desired_return"], "desired_horizon": round(point["desired_horizon"])}
    again = server.post(f"/api/checkpoints/{CCDST}/rollouts", {**body, "seed": shown["seed"], "episodes": 1})
    achieved = again["episodes"][0]["achieved_return"]
    reproduced = all(
        abs(a - d) < tolerance(points, k, d)
        for k, (a, d) in enumerate(zip(achieved, point["achieved_return"], strict=True))
    )
    assert node.get_attribute("data-reproduced") == str(reproduced).lower()
    summary = page.locator("#result .result-summary").inner_text()
    assert summary.startswith("Reproduced front point" if reproduced else "Did not reproduce front point"), summary
    assert "fell short" not in summary
    # The command that was used is a detail, with its values.
    command = page.locator("#result .result-command").inner_text()
    assert "Command used" in command and f"in {round(point['desired_horizon'])} steps" in command

    # A typed command is still judged against what was typed.
    typed = [round(point["achieved_return"][0]), round(point["achieved_return"][1], 1)]
    type_command(page, typed, round(point["desired_horizon"]))
    page.click("#run-button")
    page.wait_for_function("() => document.getElementById('result').dataset.compared === 'command'", timeout=60_000)
    assert json.loads(node.get_attribute("data-reference")) == pytest.approx(typed)


# ----------------------------------------------------------------------------- 2. the pre-filled form
@pytest.mark.parametrize("checkpoint", [CCDST, LANDER])
def test_the_prefilled_command_is_a_point_of_the_front(page: Any, server: Server, checkpoint: str) -> None:
    api = server.get(f"/api/checkpoints/{checkpoint}/front")
    open_explore(page, f"?checkpoint={checkpoint}")
    filled = [float(page.locator(f"#return-{k}").input_value()) for k in range(len(api["objective_names"]))]
    for k, value in enumerate(filled):
        values = [p["achieved_return"][k] for p in api["points"]]
        slack = 0.01 * max(max(values) - min(values), 1e-3) + 0.01  # the form rounds to a few digits
        assert min(values) - slack <= value <= max(values) + slack, (k, value, min(values), max(values))
    # It is one of the front's outcomes, not a command from far outside it.
    assert any(
        all(abs(v - p["achieved_return"][k]) <= 0.01 * max(1.0, abs(v)) for k, v in enumerate(filled))
        for p in api["points"]
    )


# ----------------------------------------------------------------------------- 3. no leaks between episodes
def test_switching_checkpoint_ends_the_running_episode_everywhere(page: Any, server: Server) -> None:
    open_explore(page, f"?checkpoint={LANDER}")
    page.select_option("#speed", "slow")  # 5 steps a second: still running when we switch
    page.click("#run-button")
    page.wait_for_function("() => /^Step [0-9]+/.test(document.getElementById('episode-status').textContent)")
    # Run again while it runs: the server replaces the first rollout (its "done" arrives first).
    page.click("#run-button")
    page.wait_for_timeout(600)
    assert server.get("/api/health")["rollouts"]["active"] == 1
    page.select_option("#checkpoint-select", CCDST)
    page.wait_for_function("() => document.getElementById('front-plots').dataset.checkpoint === 'ccdst-tiny'")
    # The server ends the lander's rollout...
    deadline = time.monotonic() + 5
    while server.get("/api/health")["rollouts"]["active"] != 0:
        assert time.monotonic() < deadline, "the lander's rollout still runs on the server"
        time.sleep(0.1)
    # ...and nothing of it reaches the page: no steps, no result, no history row.
    page.wait_for_timeout(700)
    assert page.locator("#episode-status").get_attribute("data-state") == "idle"
    assert page.locator("#history-body tr").count() == 0
    assert page.locator("#result").is_hidden()

    # A CCDST episode afterwards shows only its own steps and frames.
    page.select_option("#speed", "max")
    page.click("#run-button")
    shown = result(page)
    length = shown["length"]
    assert page.locator("#returns-plot").get_attribute("data-points") == str(length)
    assert page.locator("#scrub-label").inner_text() == f"step {length} of {length}"
    assert int(page.locator("#frame").get_attribute("data-t")) <= length - 1
    assert page.locator("#history-body tr").count() == 1
    assert page.locator("#history-body tr td.mono").inner_text() == CCDST


def test_a_new_start_replaces_the_running_episode(page: Any, server: Server) -> None:
    open_explore(page, f"?checkpoint={LANDER}")
    page.select_option("#speed", "slow")
    page.click("#run-button")
    page.wait_for_function("() => /^Step [0-9]+/.test(document.getElementById('episode-status').textContent)")
    page.select_option("#speed", "max")
    page.fill("#horizon", "5")
    page.click("#run-button")
    shown = result(page)
    # The first (stopped) episode left no trace: one history row, the charts hold the second only.
    assert page.locator("#history-body tr").count() == 1
    assert page.locator("#returns-plot").get_attribute("data-points") == str(shown["length"])
    assert page.locator("#scrub-label").inner_text() == f"step {shown['length']} of {shown['length']}"


# ----------------------------------------------------------------------------- 5. words and numbers
def test_the_four_objective_legend_has_no_null(page: Any) -> None:
    open_explore(page, f"?checkpoint={LANDER}")
    legend = page.locator("#front-legend").inner_text()
    assert "null" not in legend and "what the policy learned" in legend


def test_the_command_left_counts_down_past_zero_as_its_text_says(page: Any) -> None:
    open_explore(page)
    page.select_option("#speed", "max")
    # One step allowed and a modest treasure: CCDST needs more steps, or collects more, than asked.
    type_command(page, [-1, 0.5], 1)
    page.click("#run-button")
    shown = result(page)
    cells = page.locator("#scoreboard tbody tr").all()
    steps_left = number(cells[-1].locator("td.countdown").inner_text())
    assert steps_left == 1 - shown["length"]
    for k, row in enumerate(cells[:-1]):
        left = number(row.locator("td.countdown").inner_text())
        assert left == pytest.approx(shown["desired_return"][k] - shown["achieved_return"][k], abs=1e-3)


# ----------------------------------------------------------------------------- 6. the seed
def test_a_random_seed_is_drawn_shown_linked_and_exported(page: Any, server: Server) -> None:
    open_explore(page)
    page.select_option("#speed", "max")
    page.fill("#seed", "")
    page.click("#run-button")
    shown = result(page)
    seed = shown["seed"]
    assert isinstance(seed, int) and seed >= 0
    assert f"seed {seed}" in page.locator("#result .result-summary").inner_text()
    assert parse_qs(urlsplit(page.url).query)["seed"] == [str(seed)]
    assert page.locator("#history-body tr td").nth(5).inner_text() == f"{seed} (random)"
    with page.expect_download() as download:
        page.click("#export-json")
    exported = json.loads(Path(download.value.path()).read_text())
    assert exported[-1]["seed"] == seed
    # The drawn seed reproduces the episode.
    body = {"desired_return": shown["desired_return"], "desired_horizon": int(page.locator("#horizon").input_value())}
    again = server.post(f"/api/checkpoints/{CCDST}/rollouts", {**body, "seed": seed, "episodes": 1})
    assert again["episodes"][0]["achieved_return"] == pytest.approx(shown["achieved_return"], abs=1e-9)
    # A link with an empty seed draws one too, instead of running "random" unrecorded.
    open_explore(page, f"?checkpoint={CCDST}&return=-3,4.8&horizon=3&seed=&speed=max")
    assert result(page)["seed"] is not None


# ----------------------------------------------------------------------------- 7. errors in words
def test_form_errors_say_what_is_wrong(page: Any) -> None:
    open_explore(page)
    page.fill("#horizon", "-3")
    page.click("#run-button")
    assert page.locator("#horizon-error").inner_text().startswith("At least 1 step")
    page.fill("#horizon", "2.5")
    assert "not a whole number" in page.locator("#horizon-error").inner_text()
    open_explore(page, f"?checkpoint={CCDST}&return=3&horizon=4&seed=0")
    assert "gives one desired-return value, but" in page.locator("#form-error").inner_text()


def test_an_above_maximum_command_is_judged_against_what_the_policy_aims_for(page: Any, server: Server) -> None:
    summary = next(c for c in server.get("/api/checkpoints") if c["id"] == CCDST)
    cap = summary["max_return"][1]
    open_explore(page)
    page.select_option("#speed", "max")
    type_command(page, [-2, cap + 50], 3)
    page.click("#run-button")
    assert "the most this policy was trained to ask for" in page.locator("#return-1-error").inner_text()
    result(page)
    reference = json.loads(page.locator("#result").get_attribute("data-reference"))
    assert reference == pytest.approx([-2, cap])
    assert f"you typed {summary['objective_names'][1]}" in page.locator("#result").inner_text()


def test_a_broken_checkpoint_is_marked_before_it_is_picked(page: Any, server: Server) -> None:
    from e2e_helpers import copy_checkpoint

    copy_checkpoint(server, CCDST, "ccdst-broken")
    weights = server.checkpoints_dir / "ccdst-broken" / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[-1] ^= 0xFF  # the weights no longer match checkpoint.json's sha256
    weights.write_bytes(bytes(data))
    try:
        listed = {c["id"]: c for c in server.get("/api/checkpoints")}
        assert listed["ccdst-broken"]["status"] == "broken"
        assert "sha256" in (listed["ccdst-broken"]["error"] or "")
        open_explore(page)
        option = page.locator("#checkpoint-select option[value='ccdst-broken']")
        assert option.is_disabled() and "cannot be loaded" in option.inner_text()
        # A link straight to it shows one banner, and Run cannot be pressed.
        page.goto("/?checkpoint=ccdst-broken")
        page.wait_for_function("() => Number(document.getElementById('front-plots').dataset.frontPoints) > 0")
        assert "ccdst-broken" in page.locator("#banner").inner_text()
        assert page.locator("#banner .banner-item").count() == 1
        # Compare does not offer it.
        page.goto("/compare.html")
        page.wait_for_selector("#sources input[type=checkbox]", state="attached")
        assert page.locator("#sources input[data-key='ckpt:ccdst-broken']").count() == 0
    finally:
        import shutil

        shutil.rmtree(server.checkpoints_dir / "ccdst-broken")


# ----------------------------------------------------------------------------- 4. one front, dominance marked
@pytest.mark.parametrize("checkpoint", [CCDST, LANDER])
def test_dominated_points_are_marked_and_every_page_counts_the_front_alike(
    page: Any, server: Server, checkpoint: str
) -> None:
    api = server.get(f"/api/checkpoints/{checkpoint}/front")
    flags = dominated(api["points"])
    assert [p["dominated"] for p in api["points"]] == flags
    distinct = {
        tuple(round(v, 4) for v in p["achieved_return"]) for p, d in zip(api["points"], flags, strict=True) if not d
    }
    open_explore(page, f"?checkpoint={checkpoint}")
    assert page.locator("#front-count").get_attribute("data-on-front") == str(len(distinct))
    assert page.locator("#front-count").inner_text().startswith(f"{len(distinct)} on the front")
    plot = "front-plot" if len(api["objective_names"]) == 2 else "front-splom"
    symbols = page.evaluate(
        "(id) => document.getElementById(id)._fullData.find((t) => t.meta === 'front').marker.symbol", plot
    )
    assert [s == "circle-open" for s in symbols] == flags
    page.goto(f"/compare.html?env={api['env_id']}&show={checkpoint}")
    cell = page.locator(f"#scores tr[data-key='ckpt:{checkpoint}'] td[data-score='cardinality']")
    cell.wait_for()
    assert number(cell.inner_text().replace("★", "").strip()) == len(distinct)


# ----------------------------------------------------------------------------- 10. nothing irreversible by surprise
def test_clearing_the_history_can_be_undone_and_a_link_is_copied(page: Any) -> None:
    page.context.grant_permissions(["clipboard-read", "clipboard-write"])
    open_explore(page, f"?checkpoint={CCDST}&return=-3,4.8&horizon=3&seed=2&speed=max")
    result(page)
    url = page.url
    page.locator("#history-body tr button", has_text="Copy link").click()
    page.wait_for_function("() => document.querySelector('#banner [data-key=\"copied\"]')")
    assert page.url == url  # it copied, it did not navigate
    copied = page.evaluate("() => navigator.clipboard.readText()")
    assert parse_qs(urlsplit(copied).query)["seed"] == ["2"]
    page.click("#clear-history")
    assert page.locator("#history-body tr").count() == 0
    page.locator('#banner [data-key="history"]').get_by_role("button", name="Undo").click()
    assert page.locator("#history-body tr").count() == 1


def test_a_run_pressed_while_offline_does_not_fire_later_and_one_banner_says_so(page: Any) -> None:
    from server.protocol import HelloMessage, Limits

    hello = HelloMessage(
        server_version="test", limits=Limits(max_horizon=50, max_rollout_steps=500, max_episodes=100)
    ).model_dump_json()
    connections: list[Any] = []
    starts: list[str] = []

    def serve(socket: Any) -> None:
        connections.append(socket)
        socket.on_message(lambda text: starts.append(str(text)))
        if len(connections) == 1:
            socket.send(hello)
            socket.close()  # the server goes away...
        elif len(connections) <= 3:
            socket.close()  # ...and is not back at the first retries (0.5 s, then 1 s, then 2 s)
        else:
            socket.send(hello)

    page.route_web_socket("**/ws/rollout*", serve)
    open_explore(page)
    # The header says offline at once (not at its next health poll), and one banner says why.
    page.wait_for_function("() => document.getElementById('server-status').dataset.kind === 'error'", timeout=3000)
    page.click("#run-button")
    assert "Not connected" in page.locator("#banner").inner_text()
    assert page.locator('#banner [data-key="server-down"]').count() == 1
    assert page.locator("#banner .banner-item").count() == 2  # the server is away; the Run did not start
    # The socket comes back: the Run pressed while offline must not fire by itself.
    page.wait_for_function(
        "() => document.querySelector('#banner [data-key=\"server-down\"]')?.textContent.includes('Reconnected')",
        timeout=10_000,
    )
    page.wait_for_timeout(800)
    assert len(connections) == 4
    assert not [s for s in starts if '"start"' in s]
    assert page.locator("#banner .banner-item").count() == 1  # the "not connected" note went with the outage


def test_a_run_budget_above_the_servers_limit_is_said_in_words(page: Any) -> None:
    page.goto("/monitor.html")
    page.wait_for_function("() => !document.getElementById('preset').disabled")
    page.fill("#run-steps", "1000000000")
    page.click("#start-run")
    text = page.locator("#run-steps-error").inner_text()
    assert "at most 100,000,000" in text and "body." not in text


def test_the_run_budget_limit_is_the_one_the_server_states(page: Any, server: Server) -> None:
    assert server.get("/api/limits")["max_run_steps"] == 100_000_000  # what POST /api/runs enforces

    # A server stating a smaller limit: the page holds the budget to that, without asking to start.
    def smaller(route: Any) -> None:
        limits = {**server.get("/api/limits"), "max_run_steps": 5000}
        route.fulfill(status=200, content_type="application/json", body=json.dumps(limits))

    page.route("**/api/limits", smaller)
    posts: list[str] = []
    page.on("request", lambda request: request.method == "POST" and posts.append(request.url))
    page.goto("/monitor.html")
    page.wait_for_function("() => !document.getElementById('preset').disabled")
    page.wait_for_timeout(300)
    page.fill("#run-steps", "6000")
    page.click("#start-run")
    assert "at most 5,000 on this server" in page.locator("#run-steps-error").inner_text()
    assert posts == []


# ----------------------------------------------------------------------------- 11. phones
@pytest.mark.parametrize("path", [f"/?checkpoint={CCDST}", f"/?checkpoint={LANDER}", "/compare.html", "/monitor.html"])
def test_no_page_scrolls_sideways_on_a_phone(phone: Any, path: str) -> None:
    phone.goto(path)
    phone.wait_for_load_state("networkidle")
    phone.wait_for_timeout(800)
    assert phone.evaluate("() => document.documentElement.scrollWidth") <= 390
    # The whole header is on screen: every page link and the server status.
    for box in [phone.locator(s).bounding_box() for s in ["#app-header .brand", "#server-status"]] + [
        link.bounding_box() for link in phone.locator("#app-header nav a").all()
    ]:
        assert box is not None and box["x"] >= 0 and box["x"] + box["width"] <= 390


def test_on_a_phone_a_tap_runs_the_dot_and_leaves_no_tooltip(phone: Any, server: Server) -> None:
    api = server.get(f"/api/checkpoints/{CCDST}/front")
    phone.goto(f"/?checkpoint={CCDST}")
    phone.wait_for_function("() => Number(document.getElementById('front-plots').dataset.frontPoints) > 0")
    phone.select_option("#speed", "max")
    phone.locator("#front-plot").scroll_into_view_if_needed()
    index = len(api["points"]) // 2
    x, y = point_position(phone, "front-plot", index)
    phone.mouse.move(x, y)  # Plotly picks the point from the hover a tap also makes
    phone.wait_for_timeout(150)
    phone.mouse.click(x, y)
    result(phone)
    phone.wait_for_timeout(400)
    assert phone.locator("#front-plot .hoverlayer .hovertext").count() == 0


def test_the_lander_axis_titles_do_not_overlap_on_a_phone(phone: Any) -> None:
    phone.goto(f"/?checkpoint={LANDER}")
    phone.wait_for_function("() => Number(document.getElementById('front-plots').dataset.frontPoints) > 0")
    phone.wait_for_timeout(500)
    boxes = phone.evaluate(
        """() => [...document.querySelectorAll('#front-parallel .axis-title')].map((n) => {
             const r = n.getBoundingClientRect(); return [r.left, r.right, r.top, r.bottom]; })"""
    )
    assert len(boxes) == 4
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            apart = a[1] <= b[0] or b[1] <= a[0] or a[3] <= b[2] or b[3] <= a[2]
            assert apart, (a, b)


# ----------------------------------------------------------------------------- 14. compare
def test_compare_groups_baselines_scores_the_ticked_ones_and_keeps_colours_apart(page: Any, server: Server) -> None:
    baselines = [b for b in server.get("/api/baselines") if b["env_id"] == "ccdst-v0"]
    if len(baselines) < 2:
        pytest.skip("needs the repository's baseline fronts of ccdst-v0 (docs/results/data)")
    page.goto("/compare.html?env=ccdst-v0")
    page.wait_for_selector("#sources input[type=checkbox]", state="attached")
    # One group per algorithm; every choice's name stays on one line.
    algorithms = {b["algorithm"] for b in baselines}
    titles = page.locator("#sources .group-title").all_text_contents()
    assert sum(t.startswith("Baseline:") for t in titles) == len(algorithms)
    heights = page.evaluate("() => [...document.querySelectorAll('#sources .choice')].map((n) => n.offsetHeight)")
    assert max(heights) <= 1.5 * min(heights)
    # Tick a baseline that is not shown yet: it gets a row in the scores, counted like Explore counts.
    chosen = next(b for b in baselines if not page.locator(f"#sources input[data-key='base:{b['id']}']").is_checked())
    page.locator(f"#sources input[data-key='base:{chosen['id']}']").check()
    row = page.locator(f"#scores tr[data-key='base:{chosen['id']}']")
    row.wait_for()
    flags = dominated([{"achieved_return": p} for p in chosen["points"]])
    distinct = {tuple(round(v, 4) for v in p) for p, d in zip(chosen["points"], flags, strict=True) if not d}
    cell = row.locator("td[data-score='cardinality']").inner_text().replace("★", "").strip()
    assert number(cell) == len(distinct)
    # Every source has its own colour, and no two are near-duplicates.
    colours = page.evaluate(
        """() => [...document.querySelectorAll('#sources .swatch')].map((n) => {
             const [r, g, b] = getComputedStyle(n).backgroundColor.match(/\\d+/g).map(Number); return [r, g, b]; })"""
    )
    for i, a in enumerate(colours):
        for b in colours[i + 1 :]:
            assert sum((x - y) ** 2 for x, y in zip(a, b, strict=True)) ** 0.5 > 25, (a, b)


# ----------------------------------------------------------------------------- 8. one number per thing
def test_the_monitor_headline_is_the_returned_networks_and_progress_reads_right(page: Any, server: Server) -> None:
    run_id = f"{CCDST}-run"
    run = server.get(f"/api/runs/{run_id}")
    metrics = server.get(f"/api/runs/{run_id}/metrics?limit=10000")["metrics"]
    hypervolumes = {m["step"]: m["value"] for m in metrics if m["name"] == "eval/hypervolume"}
    kept_steps = [m["value"] for m in metrics if m["name"] == "eval/kept_step"]
    returned = hypervolumes[kept_steps[-1]] if kept_steps else hypervolumes[max(hypervolumes)]
    page.goto(f"/monitor.html?run={run_id}")
    page.wait_for_function("() => Number(document.getElementById('curve-hypervolume').dataset.points) > 0")
    headline = page.locator("#latest-hypervolume")
    assert float(headline.get_attribute("data-value")) == pytest.approx(returned)
    if kept_steps and returned != hypervolumes[max(hypervolumes)]:
        assert headline.inner_text().startswith("kept")
    # Explore names the same number for the run's checkpoint.
    saved = server.get(f"/api/checkpoints/{CCDST}")["metrics"]["hypervolume"]
    assert saved == pytest.approx(returned)
    shown = number(headline.inner_text().removeprefix("kept "))
    assert shown == pytest.approx(returned, rel=5e-3)
    latest = max(m["step"] for m in metrics)
    progress = page.locator("#run-facts .fact").first.inner_text()
    if run.get("steps") and latest >= run["steps"]:
        assert "budget done" in progress and " of " not in progress, progress
    page.goto(f"/?checkpoint={CCDST}")
    fact = page.locator("#checkpoint-facts .fact", has_text="Hypervolume").first.locator("dd")
    assert number(fact.inner_text()) == pytest.approx(shown)


def test_explore_says_how_much_of_the_front_its_policy_delivers(page: Any, server: Server) -> None:
    # CCDST's preset keeps the front it evaluated; the lander's settles it (settle_rounds), so the page
    # names both shares: of the front it shows, and of the commands it was trained on
    for checkpoint in (CCDST, LANDER):
        metrics = server.get(f"/api/checkpoints/{checkpoint}")["metrics"]
        page.goto(f"/?checkpoint={checkpoint}")
        fact = page.locator("#checkpoint-facts .fact", has_text="Delivered").first.locator("dd")
        text = fact.inner_text()
        assert text.startswith(f"{round(metrics['fidelity'] * 100)}% of the front's commands"), text
        if checkpoint == LANDER:
            assert metrics.get("buffer_fidelity") is not None
            assert f"(settled; {round(metrics['buffer_fidelity'] * 100)}% of the commands it was trained on)" in text
        else:
            assert "buffer_fidelity" not in metrics and "settled" not in text


def test_the_monitor_names_a_settled_fronts_numbers_the_checkpoints(page: Any, server: Server) -> None:
    # the lander's preset settles the run's front at the end: the monitor's headlines are then the
    # settled front's, which are its checkpoint's, and the fidelity chart shows that point too
    lander = server.get(f"/api/checkpoints/{LANDER}")["metrics"]
    page.goto(f"/monitor.html?run={LANDER}-run")
    page.wait_for_function("() => Number(document.getElementById('curve-fidelity').dataset.points) > 0")
    page.wait_for_function("() => document.getElementById('latest-fidelity').textContent.startsWith('settled')")
    headline = page.locator("#latest-fidelity")
    assert float(headline.get_attribute("data-value")) == pytest.approx(lander["fidelity"])
    hypervolume = page.locator("#latest-hypervolume")
    assert hypervolume.inner_text().startswith("settled")
    assert float(hypervolume.get_attribute("data-value")) == pytest.approx(lander["hypervolume"])
    names = page.evaluate("() => document.getElementById('curve-fidelity').data.map((t) => t.name)")
    assert "settled front (the run's result)" in names
    # CCDST's preset does not settle: its headline is the evaluation's
    page.goto(f"/monitor.html?run={CCDST}-run")
    page.wait_for_function("() => Number(document.getElementById('curve-fidelity').dataset.points) > 0")
    assert not page.locator("#latest-fidelity").inner_text().startswith("settled")


# ----------------------------------------------------------------------------- 15. the monitor on 4 objectives
def test_the_monitor_draws_four_objectives_as_explore_does_and_its_points_click_through(
    page: Any, server: Server
) -> None:
    run_id = f"{LANDER}-run"
    fronts = server.get(f"/api/runs/{run_id}/fronts")["fronts"]
    if not fronts:
        pytest.skip("the lander fixture run logged no front")
    points = [p for p in fronts[-1]["points"] if p.get("achieved_return")]
    page.goto(f"/monitor.html?run={run_id}")
    page.wait_for_function("() => document.getElementById('evolution-plot').dataset.view === 'all'")
    assert page.locator("#view-picker").is_visible()
    parallel = page.evaluate(
        "() => document.getElementById('evolution-parallel')._fullData?.[0]?.dimensions.map((d) => d.values.length)"
    )
    assert parallel == [len(points)] * 4
    page.wait_for_timeout(300)
    from e2e_helpers import splom_position

    target = points[0]
    page.locator("#evolution-plot").scroll_into_view_if_needed()
    click_point(page, splom_position(page, "evolution-plot", 0, 0, 1))
    page.wait_for_url("**/?checkpoint=*")
    params = parse_qs(urlsplit(page.url).query)
    # the run kept that evaluation's network (time travel): the click rolls out that network
    assert params["checkpoint"] == [f"{run_id}@{fronts[-1]['step']}"]
    assert [float(v) for v in params["return"][0].split(",")] == pytest.approx(target["desired_return"])


# ----------------------------------------------------------------------------- 9. pace
# What the page shows at the moment it marks the first step and the first frame painted (the marks
# bench/frontend_latency.py times): recorded as each mark is made, by wrapping performance.mark (a
# PerformanceObserver reports later, in a task of its own, by when more steps may be on screen).
FIRST_PAINT_PROBE = """
window.firstPaints = [];
const pageMark = performance.mark.bind(performance);
performance.mark = (name, options) => {
  const entry = pageMark(name, options);
  if (name === 'pcn:first-step' || name === 'pcn:first-frame') {
    const frame = document.getElementById('frame');
    window.firstPaints.push({
      name,
      lastStep: document.getElementById('last-step').textContent,
      frameShown: !frame.hidden && frame.complete && frame.naturalWidth > 0,
      frameT: frame.hidden ? null : frame.dataset.t,
      received: performance.getEntriesByName(name + '-received').length,
    });
  }
  return entry;
};
"""


def steps_shown(last_step: str) -> int:
    """How many steps the page shows taken ("Step 3: reward ..." says 3)."""
    return int(last_step.split(":")[0].removeprefix("Step "))


def test_the_first_step_and_first_frame_arrive_and_are_painted(page: Any, server: Server) -> None:
    page.add_init_script(FIRST_PAINT_PROBE)
    points = server.get(f"/api/checkpoints/{LANDER}/front")["points"]
    open_explore(page, f"?checkpoint={LANDER}")
    assert page.locator("#video").is_checked()
    page.locator("#points-details summary").click()
    for index in (0, 1):  # the second episode must not start on the first one's last frame
        page.evaluate("() => { window.firstPaints = []; performance.clearMarks(); }")
        page.locator(f'button[aria-label="Run point {index + 1}"]').click()
        page.wait_for_function("() => window.firstPaints.length === 2", timeout=30_000)
        marks = {paint["name"]: paint for paint in page.evaluate("() => window.firstPaints")}
        step, frame = marks["pcn:first-step"], marks["pcn:first-frame"]
        assert step["received"] == 1 and frame["received"] == 1  # each arrived before it was painted
        # The first step is on screen. The mark is made in a task posted after the animation frame
        # that painted it; on a loaded machine a later frame may paint the next steps before that task
        # runs (seen in CI: "Step 2"), so at least the first, not only the first.
        assert steps_shown(step["lastStep"]) >= 1
        # A decoded image of this episode: rendered after a step already on screen (the previous
        # episode's last frame would be of a later step than this episode has taken).
        assert frame["frameShown"] and int(frame["frameT"]) < steps_shown(frame["lastStep"])
        assert step["frameT"] is None or int(step["frameT"]) < steps_shown(step["lastStep"])
        assert result(page)["length"] == points[index]["length"]


def test_a_click_is_timed_from_its_release_and_its_link_follows_the_first_paint(page: Any, server: Server) -> None:
    """Plotly's click event carries the press; a person holding the button for a moment has not
    clicked yet, so the latency mark takes the release's time. The share link, written only once the
    first step is on screen (it is not what the person waits for), is in the address bar by the end."""
    point = server.get(f"/api/checkpoints/{CCDST}/front")["points"][0]
    open_explore(page)
    page.evaluate(
        """() => {
          window.pressedAt = window.releasedAt = null;
          addEventListener('pointerdown', (e) => (window.pressedAt = e.timeStamp), true);
          addEventListener('pointerup', (e) => (window.releasedAt = e.timeStamp), true);
        }"""
    )
    x, y = point_position(page, "front-plot", 0)
    page.mouse.move(x, y)
    page.wait_for_timeout(150)
    page.mouse.down()
    page.wait_for_timeout(300)
    page.mouse.up()
    shown = result(page)
    assert shown["desired_return"] == pytest.approx(point["desired_return"], abs=1e-3)
    timing = page.evaluate(
        "() => ({ click: performance.getEntriesByName('pcn:click')[0].startTime, pressed: window.pressedAt, "
        "released: window.releasedAt })"
    )
    assert timing["click"] == pytest.approx(timing["released"], abs=1e-3)
    assert timing["click"] - timing["pressed"] >= 250
    params = parse_qs(urlsplit(page.url).query)
    assert params["checkpoint"] == [CCDST]
    assert [float(v) for v in params["return"][0].split(",")] == pytest.approx(point["desired_return"], abs=1e-3)
    assert params["seed"] == [str(shown["seed"])]


def test_easy_to_follow_paces_by_the_episode_the_dot_will_run(page: Any, server: Server) -> None:
    api = server.get(f"/api/checkpoints/{CCDST}/front")
    points = api["points"]
    index = max(range(len(points)), key=lambda i: points[i]["length"] - points[i]["desired_horizon"])
    point = points[index]
    open_explore(page)
    assert page.locator("#speed").input_value() == "auto"
    click_point(page, point_position(page, "front-plot", index))
    result(page)
    expected = max(point["desired_horizon"], point["length"])
    assert page.locator("#episode").get_attribute("data-fps") == str(min(60, max(3, int(expected / 5 + 0.5))))
