"""Key handling against the fixed backend: what each key asks for, refusals shown."""

from __future__ import annotations

from hexdob_gcs.tui.app import ConsoleApp
from hexdob_gcs.tui.backend import FixedBackend, next_tau_s
from hexdob_gcs.tui.widgets import ConfirmScreen, ControlPanel, LogPanel


def _log(app: ConsoleApp) -> str:
    return "\n".join(app.query_one(LogPanel).lines_text)


def _panel_text(app: ConsoleApp, cls: type) -> str:
    return str(app.query_one(cls).render())


async def test_tui_dob_key_toggles_and_screen_shows_it() -> None:
    backend = FixedBackend()
    app = ConsoleApp(backend)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.pause()
        assert "DOB ON" in _panel_text(app, ControlPanel)
        await pilot.press("d")
        await app.workers.wait_for_complete()
        await pilot.pause()
        assert backend.calls == ["dob"]
        assert "DOB OFF" in _panel_text(app, ControlPanel)
        assert "DOB off" in _log(app)
        await pilot.press("d")
        await app.workers.wait_for_complete()
        await pilot.pause()
        assert "DOB ON" in _panel_text(app, ControlPanel)


async def test_tui_tau_below_bound_is_refused_with_the_bound() -> None:
    backend = FixedBackend()
    app = ConsoleApp(backend)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.pause()
        # 0.25 -> 0.20 -> ... -> 0.05 are allowed (bound 0.041); 0.04 is refused
        for _ in range(8):
            await pilot.press("minus")
            await app.workers.wait_for_complete()
        await pilot.pause()
        assert "τ 0.050" in _panel_text(app, ControlPanel)
        assert "refused" in _log(app) and "0.041" in _log(app)
        refused = [o for o in app.outcomes if not o.ok]
        assert len(refused) == 1 and "stability bound 0.041 s" in refused[0].text
        await pilot.press("plus")
        await app.workers.wait_for_complete()
        await pilot.pause()
        assert "τ 0.060" in _panel_text(app, ControlPanel)


async def test_tui_refused_action_says_why() -> None:
    backend = FixedBackend(in_air=False, refuse={"arm": "Arming denied: preflight checks failing"})
    app = ConsoleApp(backend)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.pause()
        await pilot.press("a")
        await app.workers.wait_for_complete()
        await pilot.pause()
        assert "arm refused: Arming denied: preflight checks failing" in _log(app)


async def test_tui_disarm_in_air_asks_and_no_keeps_armed() -> None:
    backend = FixedBackend(in_air=True)
    app = ConsoleApp(backend)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.pause()
        await pilot.press("x")
        await pilot.pause()
        assert isinstance(app.screen, ConfirmScreen)
        await pilot.press("n")
        await pilot.pause()
        assert backend.calls == []
        assert "disarm cancelled" in _log(app)
        await pilot.press("x")
        await pilot.pause()
        await pilot.click("#yes")
        await app.workers.wait_for_complete()
        await pilot.pause()
        assert backend.calls == ["disarm_force"]
        assert not app.view.status.armed


async def test_tui_disarm_on_ground_needs_no_confirmation() -> None:
    backend = FixedBackend(in_air=False)
    app = ConsoleApp(backend)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.pause()
        await pilot.press("x")
        await app.workers.wait_for_complete()
        assert backend.calls == ["disarm"]


async def test_tui_key_bar_is_clickable() -> None:
    backend = FixedBackend()
    app = ConsoleApp(backend)
    async with app.run_test(size=(160, 48)) as pilot:
        await pilot.pause()
        # "h hold" label: find its column in the rendered key bar and click it
        bar = app.query_one("#keys")
        text = str(bar.render())
        col = text.index("h hold") + 2
        await pilot.click("#keys", offset=(col + 1, 0))  # +1: the bar's left padding
        await app.workers.wait_for_complete()
        assert backend.calls == ["hold"]


async def test_tui_mission_prompt_starts_the_file() -> None:
    backend = FixedBackend()
    app = ConsoleApp(backend, mission_dir="")
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.pause()
        await pilot.press("m")
        await pilot.pause()
        await pilot.press(*"hover.toml")
        await pilot.press("enter")
        await app.workers.wait_for_complete()
        await pilot.pause()
        assert backend.calls == ["mission"]
        assert "mission started: hover.toml" in _log(app)


def test_tui_tau_ladder() -> None:
    assert next_tau_s(0.25, True) == 0.30
    assert next_tau_s(0.25, False) == 0.20
    assert next_tau_s(0.07, False) == 0.06
    assert next_tau_s(0.5, True) == 0.5
