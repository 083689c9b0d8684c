"""The classifier stages: one per method, each loading a model file trained by ``evsort train``.

In a pipeline file::

    [[stage]]
    use = "hats_svm"
    model = "models/balls_hats_svm.safetensors"
    unsure_below = 0.6

The stage turns every object sample into a :class:`~evsort.inspection.objects.Decision`
(class, confidence, per-class scores); below ``unsure_below`` the label is None
(unsure). It refuses samples whose ROI differs from the model's.
"""

from __future__ import annotations

from evsort.inspection.errors import ConfigError
from evsort.inspection.models import Classifier, ModelFile, load_model
from evsort.inspection.objects import Decision, ObjectSample
from evsort.inspection.stages import ClassifierStage, Field, StageConfig, StreamContext

__all__ = [
    "CnnRecencyStage",
    "HatsSvmStage",
    "MatrixLstmStage",
    "ModelClassifierConfig",
    "ModelClassifierStage",
    "ResNet18Stage",
    "SnnSpaStage",
    "SnnSurrogateStage",
]


class ModelClassifierConfig(StageConfig):
    model: str = Field("", description="Model file written by `evsort train` (.safetensors).")
    unsure_below: float = Field(
        0.0, ge=0.0, le=1.0, description="Confidence under which the decision is 'unsure' (no label)."
    )


class ModelClassifierStage(ClassifierStage):
    """Base of the classifier stages: loads ``config.model`` at set-up, then decides per sample."""

    Config = ModelClassifierConfig
    #: A model's decision depends on the sample alone: the runner's synthetic warm-up sample may go through it.
    warm_up_sample = True

    def __init__(self, config=None, **overrides):
        super().__init__(config, **overrides)
        self.classifier: Classifier | None = None
        self._loaded_from: str | None = None

    @classmethod
    def load_classifier(cls, model_file: ModelFile) -> Classifier:
        """Build this method's classifier from a model file (called by :func:`evsort.inspection.models.load_model`)."""
        from .methods import get_method

        return get_method(cls.name).load(model_file)

    def on_config_changed(self) -> None:
        if self.config.model != self._loaded_from:
            self.classifier = None

    def _ensure_loaded(self) -> Classifier:
        if self.classifier is None:
            if not self.config.model:
                raise ConfigError(
                    f"{self.name}.model: no model file given (train one with `evsort train --method {self.name}`)"
                )
            clf = load_model(self.config.model)
            if clf.method != self.name:
                raise ConfigError(
                    f"{self.name}.model: {self.config.model} is a {clf.method} model; use stage {clf.method!r} for it"
                )
            self.classifier = clf
            self._loaded_from = self.config.model
        return self.classifier

    def setup(self, context: StreamContext) -> None:
        super().setup(context)
        prepare = getattr(self._ensure_loaded(), "prepare", None)
        if prepare is not None:  # torch models: export to the inference runtime before the first object
            prepare()

    def process(self, sample: ObjectSample) -> Decision:
        return self._ensure_loaded().decide(sample, unsure_below=self.config.unsure_below)


class HatsSvmStage(ModelClassifierStage):
    name = "hats_svm"
    summary = "Linear SVM on HATS features (the paper's Table 1)."


class ResNet18Stage(ModelClassifierStage):
    name = "resnet18"
    summary = "ResNet-18 on a representation (reconstruction, HATS, frames, recency, voxel grid, histogram)."


class MatrixLstmStage(ModelClassifierStage):
    name = "matrixlstm"
    summary = "MatrixLSTM (one LSTM shared by all pixels) feeding ResNet-18, over the whole stream."


class SnnSpaStage(ModelClassifierStage):
    name = "snn_spa"
    summary = "The paper's multi-level SNN (Gabor, LIF, output layer) trained with SPA."


class SnnSurrogateStage(ModelClassifierStage):
    name = "snn_surrogate"
    summary = "Convolutional spiking network trained with surrogate gradients on spike tensors."


class CnnRecencyStage(ModelClassifierStage):
    name = "cnn_recency"
    summary = "Compact CNN on recency images, voting over several frames of the object."
