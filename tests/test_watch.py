"""``python -m madrl_fast.watch`` and ``mf.load_policy``: videos, the window, errors."""

from __future__ import annotations

import imageio.v2 as imageio
import imageio.v3 as iio
import numpy as np
import pytest

import madrl_fast as mf
from madrl_fast import watch
from tests.test_train import TINY_ENV, tiny_config

TINY_ARGS = [f"--env-option={k}={v}" for k, v in TINY_ENV.items()]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("watch") / "run"
    from madrl_fast import train

    train.train(*tiny_config(path, iterations=1, progress="off"))
    return path


def test_heuristic_gif_holds_every_frame(tmp_path, capsys):
    out = tmp_path / "h.gif"
    returns = watch.main(["--heuristic", "--env", "pursuit", *TINY_ARGS, "--episodes", "2",
                          "--video", str(out), "--fps", "10"])  # fmt: skip
    assert len(returns) == 2
    frames = iio.imread(out)
    assert frames.shape[0] == 1 + 2 * 5  # the reset frame, then one per step (5-step episodes)
    printed = capsys.readouterr().out
    assert "episode 2: global return" in printed and f"wrote {out}" in printed


def test_trained_policy_mp4_and_load_policy(run_dir, tmp_path, capsys):
    out = tmp_path / "t.mp4"
    returns = watch.main([str(run_dir), "--video", str(out), "--deterministic"])
    assert len(returns) == 1
    reader = imageio.get_reader(out)
    assert sum(1 for _ in reader) == 1 + 5 and reader.get_meta_data()["fps"] > 0
    policy = mf.load_policy(run_dir, deterministic=True)
    with policy.make_env(num_envs=3) as env:
        obs, _ = env.reset(seed=0)
        actions = policy.act(obs)
        assert actions.shape == (3, 2) and actions.dtype == np.int32
        assert np.array_equal(policy.act(obs[1]), actions[1])  # one env's obs works too
    with pytest.raises(ValueError, match="obs must have shape"):
        policy.act(np.zeros((3, 2, 7), np.float32))
    with pytest.raises(ValueError, match="obs must have shape"):  # 3 agents, the task has 2
        policy.act(np.zeros((3, *obs.shape[2:]), np.float32))


def test_human_mode_shows_a_window(monkeypatch, capsys):
    pytest.importorskip("pygame")
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # pygame draws into memory, no X server
    returns = watch.main(["--random", "--env", "pursuit", *TINY_ARGS, "--fps", "1000"])
    assert len(returns) == 1


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--random", "--env", "pursuit"], "no display found"),
        (["--random", "--env", "pursuit", "--video", "x.avi"], "must end in .mp4 or .gif"),
        (["--env", "pursuit", "--video", "x.gif"], "give RUN_DIR, or --heuristic or --random"),
        (["--random", "--env", "multiant", "--preset", "pettingzoo", "--video", "x.gif"],
         "multiant has presets"),
        (["runs/none", "--video", "x.gif"], "no config.json"),
        (["--random", "--env", "pursuit", "--env-option", "colour=1", "--video", "x.gif"],
         "unknown pursuit option"),
    ],
)  # fmt: skip
def test_watch_errors_are_one_line(monkeypatch, capsys, argv, message):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(SystemExit):
        watch.main(argv)
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
