"""What retraining promotes and when: the SPF2 pipeline artifact and the promotion rule.

A pipeline (stage ``pipeline``) names an SPFNet model and the two detectors SPF2 runs with it: the one
that detects on real scans (pretrained on the labelled drives, or ``clustering``) and the one that
detects on forecast scans (fine-tuned on that model's forecasts of the labelled drives, or
``clustering``). Its version follows from those three, so the retraining alias (``production-<preset>``)
points at one pipeline artifact and every line of the alias's history names the whole pipeline; its
lineage (``spf2 artifacts lineage``) leads to the model and the detectors.

:class:`PromotionRule` is the one place where the decision is made, on the held-out scores
(:class:`PipelineScores`) of the candidate and the current pipeline, both measured on the same test drives.
"""

from __future__ import annotations

from typing import NamedTuple

from pydantic import BaseModel, ConfigDict, Field

from schemas.meta import PipelineMeta
from stages.core.code_identity import code_identity
from stages.core.config import StageParams
from stages.core.errors import InputError
from stages.core.reports import trajectory_report
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.evaluate.scaling_report import only_method_scores

STAGE = "pipeline"
PIPELINE_FILE = "pipeline.json"
CLUSTERING = "clustering"
CANDIDATE, CURRENT = "candidate", "current"
"""The method names of the two pipelines' SPF2 trajectories in the joint trajectory evaluation."""


class PipelineParams(StageParams):
    """The parts of an SPF2 pipeline (artifact versions; a detector may be ``clustering``)."""

    spfnet: str
    real_detector: str
    forecast_detector: str


def run_pipeline_record(store: ArtifactStore, params: PipelineParams) -> Artifact:
    """Publish (or find) the pipeline artifact of ``params``: ``pipeline.json`` and its :class:`PipelineMeta`;
    its inputs are the model and the learned detectors. InputError when ``spfnet`` is not a ``train`` artifact."""
    model = store.get(params.spfnet)
    if model.stage != "train":
        raise InputError(f"spfnet: {model.stage}/{model.version} is not an SPFNet model (train) artifact")
    detectors = dict.fromkeys(d for d in (params.real_detector, params.forecast_detector) if d != CLUSTERING)
    inputs = [model.version, *(store.get(d).version for d in detectors)]

    def build(writer: ArtifactWriter) -> None:
        writer.write_json(PIPELINE_FILE, params.model_dump())
        writer.write_meta(PipelineMeta(**params.model_dump()))

    return store.run_stage(STAGE, code_identity(__name__), params, inputs, build)


def pipeline_parts(artifact: Artifact) -> PipelineParams:
    """The parts of a pipeline artifact (InputError for an artifact of another stage)."""
    return PipelineParams(**artifact.read_meta(PipelineMeta).model_dump())


class PipelineScores(BaseModel):
    """A pipeline's held-out scores on the test drives."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    cd: float
    """Chamfer distance of SPFNet's forecasts, m^2, mean over every forecast step."""
    aade: float | None
    """SPF2's AADE (m, K = 1, estimated ego) up to the common recall of the joint trajectory evaluation of both
    pipelines; None when that common recall is below 1 / L (not measurable)."""
    afde: float | None
    """SPF2's AFDE (m), like ``aade``."""


class Verdict(NamedTuple):
    promote: bool
    reason: str
    """Why, in words: what the alias's history records."""


class PromotionRule(StageParams):
    """When retraining moves the alias from the current pipeline to the candidate.

    Promote iff there is no current pipeline, or the candidate is another pipeline and both hold:

    - its held-out CD is at most ``(1 + cd_tolerance)`` times the current pipeline's (the scan forecaster
      got no worse beyond the tolerance), and
    - its SPF2 AADE is lower than the current pipeline's by more than ``aade_margin`` metres (pose
      forecasting, what the pipeline is for, improved).

    The two AADEs come from one trajectory evaluation of both pipelines on the same drives, integrated up to
    their common recall; when that recall is below 1 / L neither AADE is measurable and the candidate is
    refused (there is no evidence it forecasts poses better). AADE decides because SPF2's purpose is pose
    forecasting; CD is a guard with a tolerance because a retraining trains one seed per model and CD varies
    from seed to seed, so a small increase is no evidence of a worse scan forecaster.
    """

    cd_tolerance: float = Field(0.05, ge=0.0)
    """Relative increase of held-out CD allowed (0.05: at most 5 % above the current pipeline's)."""
    aade_margin: float = Field(0.0, ge=0.0)
    """Metres by which the candidate's SPF2 AADE must be below the current pipeline's."""

    def decide(self, candidate: str, scores: PipelineScores, current: str | None,
               current_scores: PipelineScores | None) -> Verdict:
        """The verdict on ``candidate`` (pipeline version) against ``current`` (None before the first promotion)."""
        if current is None or current_scores is None:
            return Verdict(True, f"promoted {candidate}: no current pipeline to compare with "
                                 f"(held-out CD {scores.cd:.4f}, SPF2 AADE {metres(scores.aade)})")
        if candidate == current:
            return Verdict(False, f"kept {current}: the candidate is the current pipeline")
        limit = current_scores.cd * (1.0 + self.cd_tolerance)
        cds = f"held-out CD {scores.cd:.4f} against {current_scores.cd:.4f}"
        if scores.cd > limit:
            return Verdict(False, f"refused {candidate}: {cds} of the current pipeline {current}, more than "
                                  f"{self.cd_tolerance:.0%} worse")
        if scores.aade is None or current_scores.aade is None:
            return Verdict(False, f"refused {candidate}: SPF2 AADE not measurable on the held-out drives (common "
                                  f"recall below 1 / L; {cds} of the current pipeline {current})")
        aades = f"SPF2 AADE {scores.aade:.3f} m against {current_scores.aade:.3f} m"
        if scores.aade < current_scores.aade - self.aade_margin:
            return Verdict(True, f"promoted {candidate}: {aades} of the current pipeline {current}, {cds} "
                                 f"(within {self.cd_tolerance:.0%})")
        margin = f" by more than {self.aade_margin:.3f} m" if self.aade_margin else ""
        return Verdict(False, f"refused {candidate}: {aades} of the current pipeline {current} is not "
                              f"lower{margin} ({cds})")


PROMOTION_RULE = PromotionRule()
"""The rule retraining promotes by (recorded in each decision)."""


def metres(value: float | None) -> str:
    return "not measurable" if value is None else f"{value:.3f} m"


def single_method_cd(evaluation: Artifact) -> float:
    """Mean CD (m^2, all steps) of a scan evaluation that scored exactly one method."""
    cd = only_method_scores(evaluation)["cd"]
    if cd is None:
        raise InputError(f"evaluation {evaluation.version} has no CD (every predicted cloud was empty)")
    return float(cd)


def trajectory_scores(evaluation: Artifact, method: str) -> tuple[float | None, float | None]:
    """(AADE, AFDE) in metres of ``method`` in a trajectory evaluation (None: below the common recall)."""
    methods = trajectory_report(evaluation).methods
    if method not in methods:
        raise InputError(f"trajectory evaluation {evaluation.version} has no method {method!r}; it has {sorted(methods)}")
    return methods[method].aade, methods[method].afde


def pipeline_scores(scans: Artifact, trajectories: Artifact, method: str) -> PipelineScores:
    """The held-out scores of one pipeline: CD of its single-method scan evaluation, AADE / AFDE of
    ``method`` in the joint trajectory evaluation."""
    aade, afde = trajectory_scores(trajectories, method)
    return PipelineScores(cd=single_method_cd(scans), aade=aade, afde=afde)
