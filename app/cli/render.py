"""``evsort render``: a labelled grid of object samples in one representation, with the CBW contrast curve."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from evsort.inspection.errors import ConfigError, FormatError

REPRESENTATIONS = ("reconstruction", "hats", "time_surface", "recency", "voxel_grid", "histogram", "spikes",
                   "matrixlstm_input")
WINDOWS = ("cbw", "random", "full")


def _two_channels(a: np.ndarray) -> np.ndarray:
    """(2, H, W) OFF/ON -> RGB: OFF red, ON green, each scaled to its own maximum."""
    rgb = np.zeros((*a.shape[1:], 3), np.float32)
    for c, ch in ((0, 0), (1, 1)):
        m = float(a[c].max())
        if m > 0:
            rgb[..., ch] = a[c] / m
    return rgb


def _signed(a: np.ndarray) -> np.ndarray:
    """Signed map -> RGB: positive green, negative red, mid-grey 0."""
    m = float(np.abs(a).max()) or 1.0
    v = a / m
    rgb = np.full((*a.shape, 3), 0.5, np.float32)
    rgb[..., 0] = 0.5 + 0.5 * np.clip(-v, 0, 1)
    rgb[..., 1] = 0.5 + 0.5 * np.clip(v, 0, 1)
    rgb[..., 2] = 0.5 - 0.5 * np.abs(v)
    return rgb


def display_image(name: str, sample) -> tuple[np.ndarray, str]:
    """The representation ``name`` of ``sample`` (its window set) as an RGB or grey image, and a caption."""
    from evsort.plugins import representations as R

    ev = sample.events
    if name == "reconstruction":
        return R.reconstruction(sample), "grey: complementary filter"
    if name == "hats":
        return _two_channels(R.hats_image(R.hats(sample), ev.width, ev.height, 3)), "OFF red, ON green"
    if name == "time_surface":
        return _two_channels(R.time_surface(sample)), "OFF red, ON green"
    if name == "recency":
        return R.recency(sample).astype(np.float32) / 255.0, "grey: recency"
    if name == "voxel_grid":
        v = R.voxel_grid(sample, n_bins=5)
        return _signed(v.sum(axis=0)), "sum of 5 bins, signed"
    if name == "histogram":
        return _two_channels(R.histogram(sample)), "OFF red, ON green"
    if name == "spikes":
        return _two_channels(R.spikes(sample).sum(axis=0).astype(np.float32)), "spike bins, OFF red, ON green"
    if name == "matrixlstm_input":
        a, b = sample.fully_visible_us or (None, None)
        seq = R.matrixlstm_input(ev, t_start=a, t_end=b)
        img = seq.scatter(seq.lengths[:, None].astype(np.float32))[0]
        return img / max(float(img.max()), 1.0), "events per pixel (whole stream)"
    raise ConfigError(f"unknown representation {name!r}; choose one of {', '.join(REPRESENTATIONS)}")


def load_samples(source: Path, n: int, config: str, seed: int) -> list:
    """Up to ``n`` samples with events from an object data set, or tracked in a recording with pipeline ``config``."""
    from evsort.datasets.objects_h5 import is_object_dataset, open_object_dataset

    if not source.exists():
        raise FormatError(source, "no such file")
    if is_object_dataset(source):
        with open_object_dataset(source) as ds:
            if len(ds) == 0:
                raise FormatError(source, "the data set holds no samples")
            rng = np.random.default_rng(seed)
            idx = np.sort(rng.choice(len(ds), size=min(n, len(ds)), replace=False))
            return [ds[int(i)] for i in idx]
    from .track_cli import track_file

    samples, _ = track_file(source, config)
    samples = [s for s in samples if len(s.events)]
    if not samples:
        raise FormatError(source, f"the {config!r} pipeline found no objects")
    return samples[:n]


def montage(samples: list, name: str, window: str, out: Path, *, window_us: int, curve: bool, seed: int,
            columns: int | None = None, title: str | None = None) -> None:
    """Draw ``samples`` in representation ``name`` on a labelled grid and write it to ``out`` (PNG)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ConfigError("evsort render needs matplotlib (pip install 'evsort[bench]')") from None
    from evsort.plugins.windows import cbw, full_window, random_window

    if window not in WINDOWS:
        raise ConfigError(f"unknown window {window!r}; choose one of {', '.join(WINDOWS)}")
    n = len(samples)
    cols = columns or int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    per = 2 if curve else 1
    fig = plt.figure(figsize=(2.0 * cols, (2.3 + (0.8 if curve else 0)) * rows), dpi=80)
    grid = fig.add_gridspec(rows * per, cols, height_ratios=([3, 1] if curve else [1]) * rows,
                          hspace=0.8 if curve else 0.45)
    for k, s in enumerate(samples):
        r, c = divmod(k, cols)
        res = cbw(s, window_us=window_us) if (window == "cbw" or curve) else None
        if window == "cbw":
            s.window_us = res.best
        elif window == "random":
            s.window_us = random_window(s, window_us=window_us, seed=np.random.default_rng([seed, s.object_id]))
        else:
            s.window_us = full_window(s)
        img, caption = display_image(name, s)
        ax = fig.add_subplot(grid[r * per, c])
        ax.imshow(img, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
        ax.set_xticks([])
        ax.set_yticks([])
        n_win = len(s.windowed_events())
        ax.set_title(f"#{s.object_id} {s.label or ''}\n{n_win} ev", fontsize=7)
        if curve:
            axc = fig.add_subplot(grid[r * per + 1, c])
            t0 = res.starts[0][0]
            for starts, contrast in zip(res.starts, res.contrast):
                axc.plot((starts - t0) / 1e3, contrast, lw=0.8, color="k")
            axc.axvline((s.window_us[0] - t0) / 1e3, color="tab:red", lw=0.8)
            axc.tick_params(labelsize=5)
            axc.set_xlabel("window start, ms", fontsize=5, labelpad=1)
    fig.suptitle(title or f"{name}, {window} window of {window_us} us ({caption})", fontsize=9, y=1.02)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)


def register(app: typer.Typer) -> None:
    @app.command("render")
    def render(
        source: Path = typer.Argument(..., help="Recording (tracked with --config) or object data set (.h5)."),
        repr_: str = typer.Option("reconstruction", "--repr", "-r", help=f"One of {', '.join(REPRESENTATIONS)}."),
        window: str = typer.Option("cbw", "--window", "-w", help="cbw, random or full."),
        samples: int = typer.Option(16, "--samples", "-n", min=1, help="Samples in the grid."),
        window_us: int = typer.Option(2500, "--window-us", min=1,
                                      help="Window length T (paper: 2500 balls, 1500 beans)."),
        curve: bool = typer.Option(False, "--curve", help="Draw each sample's CBW contrast curve under it."),
        config: str = typer.Option("freefall", "--config", "-c", help="Pipeline for a recording: preset or TOML."),
        seed: int = typer.Option(0, "--seed", help="Which samples of a data set, and the random windows."),
        out: Path = typer.Option(Path("montage.png"), "--out", "-o", help="PNG to write."),
    ):
        """Draw a labelled grid of object samples in one representation (and the CBW contrast curve)."""
        if repr_ not in REPRESENTATIONS:
            raise ConfigError(f"unknown representation {repr_!r}; choose one of {', '.join(REPRESENTATIONS)}")
        if window not in WINDOWS:
            raise ConfigError(f"unknown window {window!r}; choose one of {', '.join(WINDOWS)}")
        if not out.parent.exists():
            raise FormatError(out, f"output folder {out.parent} does not exist")
        chosen = load_samples(source, samples, config, seed)
        montage(chosen, repr_, window, out, window_us=window_us, curve=curve, seed=seed)
        print(f"wrote {out} ({len(chosen)} samples, {repr_}, {window} window)")
