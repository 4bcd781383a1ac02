"""An optional YOLOv8n student (the paper's) via ultralytics, set up to run fully offline.

ultralytics is AGPL-3.0, so it is an optional extra: `pip install -e .[yolo]` (`yolo_setup`).
"""

from __future__ import annotations

import copy
import importlib.util
import logging
import shutil
import tempfile
import time
import weakref
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from vlmvac.metrics.detection import match_boxes
from vlmvac.student.calibration import (
    CALIBRATIONS,
    Platt,
    calibration_sample,
    fit_calibration,
)
from vlmvac.student.familiarity import FamiliarDetector, Familiarity, fit_familiarity
from vlmvac.student.train import TrainStats
from vlmvac.student.yolo_ckpt import read_extras, save_unfitted, write_extras
from vlmvac.student.yolo_recipe import recipe_overrides
from vlmvac.student.yolo_setup import INSTALL_HINT, import_ultralytics, torch_globals
from vlmvac.tools.export import export_yolo
from vlmvac.types import CLASS_NAMES, Detections, Label

if TYPE_CHECKING:
    from vlmvac.config import RunConfig

log = logging.getLogger(__name__)

BASE_CFG = "yolov8n.yaml"
MIN_CONF = 0.01  # confidence floor of predict: the gate and F1 look at much higher ones
# Backbone stages pooled for the familiarity bank: the C2f outputs at strides 8 and 16 and SPPF at
# 32 (yolov8n.yaml's layers 4, 6 and 9), as the built-in student pools its s4, s8 and s16.
FEATURE_LAYERS = (4, 6, 9)
YOLO_CALIBRATIONS = (*CALIBRATIONS, "none")  # none: ultralytics' raw scores
CALIB_FRACTION = 0.2  # as the built-in student's default
# Calibration fits the boxes ultralytics itself would report (its predict conf, 0.25): the many
# hopeless ones below would pull the map's slope and leave it underconfident near 0.9.
CALIB_FLOOR = 0.25


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, np.float64), 1e-6, 1 - 1e-6)
    return np.log(p / (1 - p))


class YoloStudent(FamiliarDetector):
    """YOLOv8n (ultralytics) behind the BuiltinStudent interface: predict, fit, save, load."""

    takes_weights = True  # --student-weights replaces the pretrained base

    def __init__(
        self,
        weights: str | Path | None = None,
        image_size: int = 160,
        device: str = "cpu",
        config_dir: Path | None = None,
        *,
        batch_size: int = 16,
        warn_random_init: bool = True,
        recipe: str = "nightly",
        calibration: str = "anchored",
    ):
        if image_size % 32:
            raise ValueError(
                f"image_size must be a multiple of 32 (YOLO's stride), got {image_size}"
            )
        import_ultralytics(config_dir)
        self.image_size = image_size
        self.device = device
        self.batch_size = batch_size
        recipe_overrides(recipe, batch_size)  # an unknown name fails here, not at night
        self.recipe = recipe
        if calibration not in YOLO_CALIBRATIONS:
            raise ValueError(f"calibration must be one of {', '.join(YOLO_CALIBRATIONS)}")
        self.calibration = calibration
        # class index -> Platt map of the raw score's logit; empty: the raw scores stand
        self.calibrated: dict[int, Platt] = {}
        self._dir = Path(tempfile.mkdtemp(prefix="vlmvac-yolo-"))
        self._finalizer = weakref.finalize(self, shutil.rmtree, self._dir, ignore_errors=True)
        self._weights: Path | None = None  # the .pt behind self.model (None: built from yaml)
        self.familiarity: Familiarity | None = None
        if weights is None:
            if warn_random_init:
                log.warning(
                    "YoloStudent: no weights given, building %s with nc=2 from random init "
                    "(no pretrained weights)",
                    BASE_CFG,
                )
            self.model = self._from_yaml(image_size)
        else:
            self._weights = Path(weights)
            if not self._weights.is_file():
                # ultralytics would otherwise try to download a missing name like yolov8n.pt
                raise FileNotFoundError(f"YOLO weights not found: {self._weights}")
            self.model = self._load_pt(self._weights)
            self.familiarity, self.calibrated = read_extras(self._weights)

    @staticmethod
    def _from_yaml(image_size: int) -> Any:
        from ultralytics import (
            YOLO,
        )  # ultralytics (AGPL-3.0, optional) loads once a YOLO student is made
        from ultralytics.cfg import DEFAULT_CFG_DICT
        from ultralytics.nn.tasks import DetectionModel

        with torch_globals(quiet=True):
            yolo = YOLO(BASE_CFG, task="detect", verbose=False)
            net = DetectionModel(BASE_CFG, nc=len(CLASS_NAMES), verbose=False)
        net.names = dict(enumerate(CLASS_NAMES))
        # imgsz goes into a saved checkpoint's args, where `load` reads it back
        net.args = {**DEFAULT_CFG_DICT, **yolo.overrides, "imgsz": image_size}
        net.task = "detect"
        yolo.model = net
        return yolo

    def _load_pt(self, path: Path) -> Any:
        from ultralytics import (
            YOLO,
        )  # ultralytics (AGPL-3.0, optional) loads once a YOLO student is made

        with torch_globals(quiet=True):
            yolo = YOLO(str(path), task="detect", verbose=False)
        nc = len(getattr(yolo.model, "names", {}) or {})
        if nc != len(CLASS_NAMES):
            log.warning(
                "YOLO weights %s have %d classes, not %d: a new %d-class head replaces theirs",
                path,
                nc,
                len(CLASS_NAMES),
                len(CLASS_NAMES),
            )
            yolo = self._fresh_head(yolo)
        return yolo

    def _fresh_head(self, yolo: Any, seed: int = 0) -> Any:
        """The same network with a new, untrained 2-class head (as ultralytics fine-tunes COCO).

        Every layer whose shape fits is kept; the last conv of each class branch starts fresh
        with YOLOv8's prior bias (p ~ 1e-3), so the new student is unsure of everything. It is
        written as a checkpoint, so the first fit starts from these weights, not from the yaml.
        """
        from ultralytics.cfg import (
            DEFAULT_CFG_DICT,
        )  # ultralytics (AGPL-3.0, optional) loads once a YOLO student is made
        from ultralytics.nn.tasks import DetectionModel

        old = yolo.model
        with torch_globals(quiet=True):
            torch.manual_seed(seed)
            net = DetectionModel(copy.deepcopy(old.yaml), nc=len(CLASS_NAMES), verbose=False)
        state = net.state_dict()
        kept = {
            k: v
            for k, v in old.float().state_dict().items()
            if k in state and v.shape == state[k].shape
        }
        state.update(kept)
        net.load_state_dict(state)
        net.names = dict(enumerate(CLASS_NAMES))
        net.args = {**DEFAULT_CFG_DICT, **yolo.overrides, "imgsz": self.image_size}
        net.task = "detect"
        yolo.model = net
        path = self._dir / f"head-{time.time_ns()}.pt"
        save_unfitted(yolo, path)
        self._weights = path
        self.familiarity, self.calibrated = None, {}
        return self._load_pt(path)

    @property
    def n_params(self) -> int:
        """Number of parameters of the network."""
        return sum(p.numel() for p in self.model.model.parameters())

    def features(self, images: list[np.ndarray] | np.ndarray, batch_size: int = 64) -> np.ndarray:
        """(N, D) pooled backbone features (FEATURE_LAYERS) of each frame, as the bank holds."""
        return self._predict(images, batch_size)[1]

    def _predict(
        self, images: list[np.ndarray] | np.ndarray, batch_size: int, raw: bool = False
    ) -> tuple[list[Detections], np.ndarray]:
        """Detections (calibrated scores unless `raw`) and pooled backbone features of each
        image, in one pass."""
        out: list[Detections] = []
        kw = dict(imgsz=self.image_size, conf=MIN_CONF, device=self.device, save=False)
        if self.model.predictor is None and len(images):
            # ultralytics runs a (fused) copy of the net, made on its first predict: the hooks
            # go on that copy (hooked before, a copy would keep stale hooks of its own)
            blank = np.zeros((self.image_size, self.image_size, 3), np.uint8)
            with torch_globals(quiet=True):
                self.model.predict(source=[blank], verbose=False, **kw)
        layers = self._runtime_net().model
        pooled: list[list[torch.Tensor]] = [[] for _ in FEATURE_LAYERS]

        def hook(k: int):
            def fn(_m: Any, _i: Any, output: torch.Tensor) -> None:
                pooled[k].append(output.detach().float().mean((2, 3)).cpu())

            return fn

        handles = [layers[j].register_forward_hook(hook(k)) for k, j in enumerate(FEATURE_LAYERS)]
        try:
            with torch_globals(quiet=True):
                for i in range(0, len(images), batch_size):
                    # ultralytics treats numpy arrays as BGR (cv2 convention): flip our RGB
                    chunk = [
                        np.ascontiguousarray(np.asarray(im)[..., 2::-1])
                        for im in images[i : i + batch_size]
                    ]
                    results = self.model.predict(source=chunk, verbose=False, **kw)
                    for r in results:
                        b = r.boxes
                        if b is None or len(b) == 0:
                            out.append(Detections.empty())
                            continue
                        cls = b.cls.cpu().numpy().astype(np.int64)
                        conf = b.conf.cpu().numpy().astype(np.float32)
                        out.append(
                            Detections(
                                b.xyxy.cpu().numpy().astype(np.float32),
                                conf if raw else self._calibrate_scores(conf, cls),
                                cls,
                            )
                        )
        finally:
            for h in handles:
                h.remove()
        if not out:
            return out, np.zeros((0, 0), np.float32)
        blocks = [torch.cat(p).numpy() for p in pooled]
        # a warm-up forward (on GPUs) would come first: keep the images' own rows
        feats = np.concatenate([b[len(b) - len(out) :] for b in blocks], axis=1)
        return out, feats.astype(np.float32)

    def _calibrate_scores(self, conf: np.ndarray, cls: np.ndarray) -> np.ndarray:
        out = conf.copy()
        for c, platt in self.calibrated.items():
            on = cls == c
            if on.any():
                out[on] = platt(_logit(conf[on]))
        return out

    def calibrate(self, images: Sequence[np.ndarray] | np.ndarray, labels: Sequence[Label]) -> None:
        """Fit a Platt map per class so a box scored p is right about p of the time.

        YOLOv8's class scores are trained towards each box's IoU with its truth (the
        task-aligned assigner's targets), not towards the chance that the box is right: at
        small image sizes, where few boxes reach IoU 0.9, a right box rarely scores 0.9. The
        gate reads 0.9 as the built-in student's calibrated scores mean it.
        """
        raw = self._predict(images, 64, raw=True)[0] if len(images) else []
        self._fit_calibration(raw, labels)

    def _fit_calibration(self, dets: Sequence[Detections], labels: Sequence[Label]) -> None:
        """`calibrate` from the frames' raw detections."""
        if self.calibration == "none" or len(dets) == 0:
            self.calibrated = {}
            return
        scores: dict[int, list[np.ndarray]] = {}
        right: dict[int, list[np.ndarray]] = {}
        for d, lab in zip(dets, labels, strict=True):
            ok = match_boxes(d.boxes, d.scores, d.classes, lab.boxes, lab.classes)
            for c in np.unique(d.classes):
                on = (d.classes == c) & (d.scores >= CALIB_FLOOR)
                scores.setdefault(int(c), []).append(d.scores[on])
                right.setdefault(int(c), []).append(ok[on])
        self.calibrated = {}
        for c in scores:
            z, y = _logit(np.concatenate(scores[c])), np.concatenate(right[c])
            if len(z):
                self.calibrated[c] = fit_calibration(z, y, self.calibration)

    def _runtime_net(self) -> Any:
        """The DetectionModel that predict runs (the predictor's copy, else our own)."""
        backend = getattr(getattr(self.model.predictor, "model", None), "backend", None)
        net = getattr(backend, "model", None)
        return net if hasattr(net, "model") else self.model.model

    def fit(
        self,
        images: Sequence[np.ndarray] | np.ndarray,
        labels: list[Label],
        epochs: int,
        max_seconds: float | None = None,
        seed: int = 0,
        progress: bool = False,
    ) -> TrainStats:
        """Fine-tune from the current weights, then refit the familiarity bank on these frames
        and the calibration on a sample of them (as the built-in student does).

        The first fit of a student built from the yaml starts from random init.
        """
        if len(images) != len(labels):
            raise ValueError(f"{len(images)} images for {len(labels)} labels")
        n = len(images)
        if n == 0 or epochs <= 0:
            return TrainStats(0, 0, 0, 0.0, 0.0, float("nan"))
        with tempfile.TemporaryDirectory(prefix="vlmvac-yolo-fit-") as tmp:
            data = export_yolo(images, labels, Path(tmp) / "data")
            stats = self.train_on(data, n, epochs, max_seconds, seed, progress)
        # one pass gives the bank's features and the raw boxes the calibration is fitted on
        raw, feats = self._predict(images, 64, raw=True)
        self.familiarity = fit_familiarity(feats, None, seed)
        idx = calibration_sample(n, CALIB_FRACTION, seed)
        self._fit_calibration([raw[i] for i in idx], [labels[i] for i in idx])
        write_extras(self._weights, self.familiarity, self.calibrated)
        return stats

    def train_on(
        self,
        data: Path,
        n: int,
        epochs: int,
        max_seconds: float | None = None,
        seed: int = 0,
        progress: bool = False,
        overrides: dict | None = None,
    ) -> TrainStats:
        """Train on a YOLO dataset (data.yaml of n frames, any classes) from the current weights;
        `overrides` are train() arguments over the recipe's."""
        counts = {"epochs": 0, "batches": 0, "in_epoch": 0}
        last_loss = [float("nan")]
        bar = None
        if progress:  # the built-in student's bar, not ultralytics' log lines
            from tqdm.auto import tqdm

            steps = epochs * -(-n // min(self.batch_size, n))
            bar = tqdm(total=steps, desc="student fit", unit="step", leave=False)

        threads = torch.get_num_threads()

        def train_start(tr: Any) -> None:
            # ultralytics' select_device sets torch to cpu_count - 1 threads (1 on 2 cores):
            # train on the threads this run was given
            torch.set_num_threads(threads)

        def epoch_start(tr: Any) -> None:
            counts["in_epoch"] = 0

        def batch_end(tr: Any) -> None:
            counts["batches"] += 1
            counts["in_epoch"] += 1
            if bar is not None:
                bar.update()

        def epoch_end(tr: Any) -> None:
            if counts["in_epoch"] >= len(tr.train_loader):
                counts["epochs"] += 1
            tl = tr.tloss
            if tl is not None:
                last_loss[0] = float(sum(tl.values()) if isinstance(tl, dict) else tl.sum())

        def fit_epoch_end(tr: Any) -> None:
            # with `time` set, ultralytics re-plans epochs to fill the time: keep `epochs` a cap
            if counts["epochs"] >= epochs:
                tr.stop = True

        with tempfile.TemporaryDirectory(prefix="vlmvac-yolo-runs-") as tmp:
            model = self.model
            for event, fn in (
                ("on_train_start", train_start),
                ("on_train_epoch_start", epoch_start),
                ("on_train_batch_end", batch_end),
                ("on_train_epoch_end", epoch_end),
                ("on_fit_epoch_end", fit_epoch_end),
            ):
                model.add_callback(event, fn)
            kwargs: dict[str, Any] = dict(
                data=str(data),
                epochs=epochs,
                imgsz=self.image_size,
                batch=min(self.batch_size, n),
                device=self.device,
                workers=0,
                plots=False,
                val=False,
                amp=False,
                seed=seed,
                exist_ok=True,
                project=str(Path(tmp) / "runs"),
                name="train",
                verbose=False,
            )
            kwargs.update(recipe_overrides(self.recipe, kwargs["batch"]))
            kwargs.update(overrides or {})
            if max_seconds is not None:
                kwargs["time"] = max_seconds / 3600
            t0 = time.perf_counter()
            try:
                with torch_globals(quiet=True):
                    model.train(**kwargs)
            finally:
                if bar is not None:
                    bar.close()
            secs = time.perf_counter() - t0
            last = Path(model.trainer.last)
            if not last.is_file():
                raise RuntimeError(f"ultralytics saved no last.pt under {last.parent}")
            dst = self._dir / f"weights-{time.time_ns()}.pt"
            shutil.copyfile(last, dst)
        old = self._weights
        # a fresh YOLO: no callbacks or trainer left attached
        from ultralytics import (
            YOLO,
        )  # ultralytics (AGPL-3.0, optional) loads once a YOLO student is made

        with torch_globals(quiet=True):
            self.model = YOLO(str(dst), task="detect", verbose=False)
        self._weights = dst
        self.familiarity, self.calibrated = None, {}
        if old is not None and old.parent == self._dir:
            old.unlink(missing_ok=True)
        done = counts["epochs"]
        return TrainStats(
            epochs=done,
            steps=counts["batches"],
            sample_steps=done * n,
            seconds=secs,
            images_per_s=done * n / secs if secs > 0 else 0.0,
            final_loss=last_loss[0],
        )

    def save(self, path: str | Path) -> None:
        """Write the weights (and familiarity bank) as an ultralytics .pt file (YOLO(path) loads it)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if self._weights is not None:
            if self._weights.resolve() != path.resolve():
                shutil.copyfile(self._weights, path)
        else:
            save_unfitted(self.model, path)

    @classmethod
    def from_config(cls, cfg: RunConfig, base: Path | None = None) -> YoloStudent:
        """The run's base: the user's weights (e.g. COCO yolov8n.pt) with a new 2-class head,
        else `base`, pretrained on the pretraining world (`vlmvac pretrain`), else the yaml."""
        weights = cfg.student_weights or base
        return cls(
            weights=weights,
            image_size=cfg.image_size,
            device=cfg.yolo.device,
            recipe=cfg.yolo.recipe,
            calibration=cfg.calibration,
        )

    def follow_run(self, cfg: RunConfig) -> None:
        """Train tonight by the run's recipe, whatever the loaded checkpoint was trained by."""
        recipe_overrides(cfg.yolo.recipe, self.batch_size)
        self.recipe = cfg.yolo.recipe
        self.calibration = cfg.calibration

    @classmethod
    def config_problem(cls, cfg: RunConfig) -> tuple[str, str] | None:
        """(field, why) when `cfg` asks what this student cannot do, else None."""
        if importlib.util.find_spec("ultralytics") is None:
            return "student", f"--student yolov8n needs ultralytics (AGPL-3.0): {INSTALL_HINT}"
        if cfg.image_size % 32:
            why = f"yolov8n needs --image-size a multiple of 32 (its stride), not {cfg.image_size}"
            return "image_size", why
        return None

    @classmethod
    def local_problem(cls, cfg: RunConfig) -> tuple[str, str] | None:
        """(field, why) when this machine has no `cfg.yolo.device` for torch, else None."""
        if cfg.yolo.device == "cuda" and not torch.cuda.is_available():
            why = "torch sees no CUDA GPU on this machine (torch.cuda.is_available() is False)"
            return "device", f"{why}; use --device cpu"
        return None

    @classmethod
    def load(
        cls,
        path: str | Path,
        *,
        image_size: int | None = None,
        device: str = "cpu",
        config_dir: Path | None = None,
    ) -> YoloStudent:
        """A student from a .pt file; image_size defaults to the size it was trained at (or 160)."""
        s = cls(str(path), image_size=image_size or 160, device=device, config_dir=config_dir)
        trained = s.model.overrides.get("imgsz")
        if image_size is None and isinstance(trained, int) and trained % 32 == 0:
            s.image_size = trained
        return s
