"""The knobs of a run (`Config`), the recipes it trains (`Recipe`) and the seed of each training job."""
from __future__ import annotations

import dataclasses
import zlib

from .common import TRANSFORMS


@dataclasses.dataclass(frozen=True)
class Config:
    """Every knob of a run; the card records the ones that shape a model."""

    seed: int = 1
    threads: int = 1
    quick: bool = False
    epochs_max: int = 100
    patience: int = 5
    batch: int = 16
    learning_rate: float = 1e-3
    validation_fraction: float = 0.2
    conv_filters: int = 64
    conv_kernel: int = 3
    conv_l1: float = 1e-4
    conv_l2: float = 1e-3
    dense_l2: float = 1e-3
    dropout: float = 0.5
    cnn_lstm_units: int = 100
    cnn_dense_units: int = 100
    lstm_units: int = 64
    lstm_dense_units: int = 32
    # The model for every moment (recipe `lstm`): its own early stopping and validation split.
    every_frame_patience: int = 15
    every_frame_dropout: float = 0.2
    # Faster than the paper's 1e-3: the first frames' answers hang on small differences of the
    # (globally standardised) inputs, which need large input weights; at 1e-3 the network had not
    # even fitted its training transports' first frames when the later ones stopped improving.
    every_frame_learning_rate: float = 3e-3
    # The loss after every frame: (1 - w) of it spread over the transport's frames (1/n each), w on
    # its last frame, the answer the paper trains alone (without it, the last frames' answers, where
    # the movement ends, were the least accurate).
    last_frame_weight: float = 0.3
    validation_subjects: int = 3
    max_folds: int | None = None  # quick or --folds: only the first this many LOSO folds
    max_train_rows: int | None = None  # quick: a subset of each training fold

    def hyperparameters(self, recipe: "Recipe | None" = None) -> dict:
        """The settings that define the networks and their training (for the card)."""
        keys = ["epochs_max", "patience", "batch", "learning_rate", "validation_fraction", "conv_filters",
                "conv_kernel", "conv_l1", "conv_l2", "dense_l2", "dropout", "cnn_lstm_units",
                "cnn_dense_units", "lstm_units", "lstm_dense_units"]
        out = {k: getattr(self, k) for k in keys}
        if recipe is not None and recipe.objective == "every_frame":
            out["patience"] = self.every_frame_patience
            out["dropout"] = self.every_frame_dropout
            out["learning_rate"] = self.every_frame_learning_rate
            del out["validation_fraction"]
            out.update(validation_subjects=self.validation_subjects, last_frame_weight=self.last_frame_weight,
                       early_stopping="validation Brier score of the answers after every frame",
                       head_reads_current_frame=True)
        return out

    def learning_rate_for(self, recipe: "Recipe") -> float:
        """Adam's learning rate for the recipe."""
        return self.every_frame_learning_rate if recipe.objective == "every_frame" else self.learning_rate

    def patience_for(self, recipe: "Recipe") -> int:
        """Epochs without a better validation loss before training stops."""
        return self.every_frame_patience if recipe.objective == "every_frame" else self.patience


def quick_config(seed: int, threads: int) -> Config:
    """The smoke run: two folds, a few epochs on a subset, all code paths."""
    return Config(seed=seed, threads=threads, quick=True, epochs_max=3, patience=2, every_frame_patience=2,
                  max_folds=2, max_train_rows=96)


@dataclasses.dataclass(frozen=True)
class Recipe:
    """How one kind of model is trained: its graph (`kind`), loss, validation split and input transforms."""

    key: str  # names the recipe in reports and results.json
    kind: str  # the graph: "cnn_lstm" (fixed32) or "lstm" (padded132, the recurrent state in and out)
    title: str
    # "final": cross-entropy of the answer after the transport's last frame (the paper's);
    # "every_frame": cross-entropy after every frame, each transport's frames weighted 1/n.
    objective: str
    # "stratified": 20 % of the training fold's transports per class (the paper's);
    # "subjects": whole training subjects, so validation answers are answers to people never seen.
    validation: str
    transforms: tuple = tuple(TRANSFORMS)
    exported: bool = True  # its final model is exported (a card per task and source)
    seed_name: str = ""  # the name its seeds derive from (the paper recipes keep their old names)

    @property
    def seed_key(self) -> str:
        """The name the recipe's seeds are derived from."""
        return self.seed_name or self.key


# Speed is logged too in the model for every moment: the first frames' speeds (a few mm/s to a few
# hundred) carry much of the early answer, and a log keeps them apart after standardisation.
EVERY_FRAME_TRANSFORMS = ("log1p", "log1p", "log1p", "log1p")

RECIPES = [
    Recipe("cnn_lstm", "cnn_lstm", "CNN-LSTM", "final", "stratified", seed_name="cnn_lstm"),
    Recipe("lstm_paper", "lstm", "LSTM (paper: loss at the end)", "final", "stratified", exported=False,
           seed_name="lstm"),
    Recipe("lstm", "lstm", "LSTM (every moment)", "every_frame", "subjects", transforms=EVERY_FRAME_TRANSFORMS,
           seed_name="lstm_every_frame"),
]
RECIPE = {r.key: r for r in RECIPES}
# The recipe whose model gives the partial answers, per its card's `role.partials`.
PARTIALS_RECIPE = "lstm"


def exported_recipe(kind: str) -> Recipe:
    """The recipe whose model ships as `<task>-<source>-<kind>`."""
    return next(r for r in RECIPES if r.kind == kind and r.exported)


def derived_seed(cfg: Config, *parts) -> int:
    """A seed per training job from the run seed and the job's name, independent of run order."""
    return zlib.crc32(("/".join(str(p) for p in (cfg.seed,) + parts)).encode()) & 0x7FFFFFFF
