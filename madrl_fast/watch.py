"""``python -m madrl_fast.watch``: watch a trained policy, the heuristic or random play.

::

    python -m madrl_fast.watch RUN_DIR                            # the run's trained policy
    python -m madrl_fast.watch --heuristic --env pursuit          # the task's heuristic
    python -m madrl_fast.watch --random --env waterworld
    python -m madrl_fast.watch RUN_DIR --episodes 2 --video out.mp4 --fps 15   # or out.gif

Plays ``--episodes`` episodes of one env and shows its frames in a window (``--render-mode
human``, needs a display and pygame) or writes them to ``--video`` (``rgb_array``; MP4 through
imageio's ffmpeg plugin, GIF through Pillow).  Without ``--video`` and without a display it
says so and stops.  Each episode's team (global) return is printed when it ends.  The env
autoresets on the step an episode ends, so an episode's last frame is the next one's first.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import madrl_fast as mf
from madrl_fast import registry
from madrl_fast.heuristics import NoHeuristicError, RandomPolicy, make_policy
from madrl_fast.runner.cli import add_env_option

VIDEO_SUFFIXES = (".mp4", ".gif")


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def play(env: Any, policy: Any, episodes: int, seed: int, on_frame: Any) -> list[float]:
    """Plays ``episodes`` episodes of env 0 (a one-env vector env), calling ``on_frame(frame)``
    after the reset and after every step; returns the episodes' global returns.  ``on_frame``
    returning False stops early (a closed window)."""
    returns: list[float] = []
    obs, _ = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset(None)
    if on_frame(env.render(0)) is False:
        return returns
    while len(returns) < episodes:
        obs, _, _, _, info = env.step(policy(obs))
        if info["_episode"][0]:
            returns.append(float(info["episode"]["global_return"][0]))
            print(f"episode {len(returns)}: global return {returns[-1]:.3f}", flush=True)
            if hasattr(policy, "reset"):
                policy.reset(info["_episode"])
        if on_frame(env.render(0)) is False:
            break
    return returns


class VideoWriter:
    """Frames to an MP4 (streamed through ffmpeg) or a GIF (kept, written at ``close``)."""

    def __init__(self, path: Path, fps: float) -> None:
        import imageio.v2 as imageio

        self.path, self.fps = path, fps
        self._frames: list[np.ndarray] = []
        self._mp4 = None
        if path.suffix == ".mp4":
            # macro_block_size=1: no rescaling; frames are padded to even sizes for yuv420p.
            self._mp4 = imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=1)

    def __call__(self, frame: np.ndarray) -> bool:
        if self._mp4 is not None:
            h, w = frame.shape[:2]
            frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
            self._mp4.append_data(frame)
        else:
            self._frames.append(frame)
        return True

    def close(self) -> None:
        if self._mp4 is not None:
            self._mp4.close()
        elif self._frames:
            import imageio.v3 as iio

            iio.imwrite(self.path, np.stack(self._frames), duration=1000 / self.fps, loop=0)


class Window:
    """A pygame window showing frames at ``fps``; closing it ends the playback."""

    def __init__(self, title: str, fps: float) -> None:
        try:
            import pygame
        except ImportError as exc:
            raise RuntimeError(
                "--render-mode human needs pygame (pip install pygame), or pass --video FILE"
            ) from exc
        self.pygame, self.period = pygame, 1.0 / fps
        pygame.init()
        pygame.display.set_caption(title)
        self.screen = None
        self._next = time.perf_counter()

    def __call__(self, frame: np.ndarray) -> bool:
        pg = self.pygame
        for event in pg.event.get():
            if event.type == pg.QUIT:
                return False
        if self.screen is None:
            self.screen = pg.display.set_mode((frame.shape[1], frame.shape[0]))
        self.screen.blit(pg.surfarray.make_surface(np.swapaxes(frame, 0, 1)), (0, 0))
        pg.display.flip()
        self._next += self.period
        time.sleep(max(0.0, self._next - time.perf_counter()))
        return True

    def close(self) -> None:
        self.pygame.quit()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m madrl_fast.watch",
        description="Watch a trained policy, the task's heuristic or random play.",
    )
    parser.add_argument("run_dir", nargs="?", help="a training run directory")
    who = parser.add_mutually_exclusive_group()
    who.add_argument("--heuristic", action="store_true", help="play the task's heuristic")
    who.add_argument("--random", action="store_true", help="play uniformly random actions")
    parser.add_argument("--env", choices=mf.tasks(), help="task (with --heuristic or --random)")
    parser.add_argument("--preset", help="task preset (with --heuristic or --random)")
    add_env_option(
        parser,
        "env option (with --heuristic or --random; VALUE read by literal_eval). Repeatable.",
        default=[],
    )
    parser.add_argument("--episodes", type=int, default=1, help="episodes to play (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="env reset seed (default 0)")
    parser.add_argument("--video", type=Path, help="write the frames to FILE.mp4 or FILE.gif")
    parser.add_argument("--fps", type=float, default=None, help="default: the task's")
    parser.add_argument(
        "--render-mode",
        choices=("human", "rgb_array"),
        default=None,
        help="a window (human) or frames for --video (rgb_array); default: rgb_array with "
        "--video, else human",
    )
    parser.add_argument(
        "--deterministic",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="trained policy: play its mode (default: the run's evaluation setting)",
    )
    return parser


def _policy_and_env(args: argparse.Namespace, parser: argparse.ArgumentParser) -> tuple:
    if args.run_dir is not None:
        if args.heuristic or args.random or args.env or args.preset or args.env_options:
            parser.error(
                "RUN_DIR plays the run's policy on the run's task: drop --heuristic/--random, "
                "--env, --preset and --env-option"
            )
        try:
            policy = mf.load_policy(args.run_dir, args.deterministic)
        except (FileNotFoundError, ValueError) as e:
            parser.error(str(e))
        return policy, policy.make_env(1, args.seed), f"{policy.env_id} (trained)"
    if not (args.heuristic or args.random) or args.env is None:
        parser.error("give RUN_DIR, or --heuristic or --random with --env TASK")
    presets = registry.task(args.env).presets
    if args.preset is not None and args.preset not in presets:
        parser.error(f"--preset: {args.env} has presets {list(presets)}, got {args.preset!r}")
    options = dict(args.env_options)
    if args.preset is not None:
        options["preset"] = args.preset
    try:
        env = mf.make(args.env, num_envs=1, seed=args.seed, **options)
    except (TypeError, ValueError) as e:
        parser.error(str(e))
    if args.random:
        return RandomPolicy(env, seed=args.seed), env, f"{args.env} (random)"
    try:
        return make_policy(env, seed=args.seed), env, f"{args.env} (heuristic)"
    except NoHeuristicError as e:
        env.close()
        parser.error(str(e))


def main(argv: list[str] | None = None) -> list[float]:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    if args.fps is not None and not args.fps > 0:
        parser.error("--fps must be > 0")
    mode = args.render_mode or ("rgb_array" if args.video else "human")
    if mode == "rgb_array" and args.video is None:
        parser.error("--render-mode rgb_array needs --video FILE")
    if args.video is not None and args.video.suffix not in VIDEO_SUFFIXES:
        parser.error(f"--video: the file must end in {' or '.join(VIDEO_SUFFIXES)}")
    if mode == "human" and not has_display():
        parser.error("no display found (DISPLAY is not set): pass --video FILE.mp4 or FILE.gif")
    policy, env, title = _policy_and_env(args, parser)
    fps = args.fps or env.metadata.get("render_fps", 30)
    with env:
        sink: Any = VideoWriter(args.video, fps) if args.video is not None else None
        try:
            if sink is None:
                sink = Window(f"madrl_fast: {title}", fps)
            returns = play(env, policy, args.episodes, args.seed, sink)
        except RuntimeError as e:
            print(f"{parser.prog}: error: {e}", file=sys.stderr)
            raise SystemExit(2) from None
        finally:
            if sink is not None:
                sink.close()
    if args.video is not None:
        print(f"wrote {args.video}")
    return returns


def cli() -> None:
    """Console-script entry point (``main`` returns its result; a script's exit status must
    not be that)."""
    main()


if __name__ == "__main__":
    main()
