"""Pose accuracy against COCO keypoint annotations: OKS (numpy) and COCO keypoint AP/AR
(pycocotools' COCOeval, the method of the paper's Table 1).

COCO's protocol scores a model on everything it finds: every person, however low their score (AP
ranks people by it, so a low-scoring true person only adds recall), and every joint with its
position and score (OKS takes a joint without a position as a guess at (0, 0)). So the model runs
once with its output-only thresholds at the protocol's values (``BasePoseConfig.protocol``) and
the same people, filtered by the live thresholds, give the AP a live user sees.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np

from gesturelets.skeletons.joints import joint_order
from gesturelets.inference.models.base import apply_thresholds
from gesturelets.inference.tracker import keypoint_sigmas
from gesturelets.inference.types import Person

__all__ = ["COCO_SIGMAS", "to_coco17", "oks", "match_oks", "coco_predictions", "coco_evaluate"]

#: per-keypoint OKS constants of COCO, in COCO-17 order (the tracker's table by joint name)
COCO_SIGMAS = keypoint_sigmas("coco17")


def to_coco17(keypoints: np.ndarray, joint_set: str) -> np.ndarray:
    """(..., J, C) keypoints of ``joint_set`` -> (..., 17, C) in COCO order (OpenPose's neck dropped)."""
    if joint_set == "coco17":
        return np.asarray(keypoints)
    order = joint_order(joint_set, "coco17")
    if order is None:
        raise ValueError(f"joint set {joint_set!r} lacks some COCO-17 joints")
    return np.asarray(keypoints)[..., list(order), :]


def oks(pred: np.ndarray, gt: np.ndarray, area: float) -> float:
    """Object keypoint similarity of one prediction (17, >=2) against one annotation (17, 3 with v).

    Joints the annotation does not label (v = 0) are ignored; a prediction's missing (NaN) joint
    scores 0.
    """
    gt = np.asarray(gt, dtype=np.float64).reshape(17, 3)
    vis = gt[:, 2] > 0
    if not vis.any():
        return float("nan")
    p = np.asarray(pred, dtype=np.float64)[:, :2]
    d2 = ((p - gt[:, :2]) ** 2).sum(-1)
    var = (2 * COCO_SIGMAS) ** 2
    e = d2 / var / (max(area, 1e-9) + np.spacing(1)) / 2
    sim = np.where(np.isfinite(e), np.exp(-np.where(np.isfinite(e), e, 0.0)), 0.0)
    return float(sim[vis].mean())


def match_oks(preds: list[np.ndarray], anns: list[dict]) -> list[float]:
    """For every annotation with keypoints, the OKS of the best prediction (greedy, one each; 0 if none)."""
    anns = [a for a in anns if a.get("num_keypoints", 0) > 0 and not a.get("iscrowd", 0)]
    if not anns:
        return []
    table = np.array([[oks(p, np.array(a["keypoints"]), a["area"]) for p in preds] for a in anns]).reshape(len(anns), len(preds))
    result = [0.0] * len(anns)
    table = np.where(np.isfinite(table), table, -1)
    while table.size and table.max() > 0:
        i, j = np.unravel_index(np.argmax(table), table.shape)
        result[i] = float(table[i, j])
        table[i, :] = -1
        table[:, j] = -1
    return result


def coco_predictions(image_id: int, people: list[Person], joint_set: str) -> list[dict]:
    """People -> COCO keypoint results: each joint as (x, y, its score), one without a position as
    (0, 0, 0); the result's score is the person's."""
    out = []
    for person in people:
        kp = to_coco17(person.keypoints, joint_set).astype(np.float64)
        flat = []
        for x, y, s in kp:
            if np.isfinite(x) and np.isfinite(y):
                flat += [round(float(x), 2), round(float(y), 2), round(float(s), 4)]
            else:
                flat += [0.0, 0.0, 0.0]
        out.append({"image_id": int(image_id), "category_id": 1, "keypoints": flat,
                    "score": float(person.score)})
    return out


def _cocoeval(gt, results: list[dict], img_ids: list[int], verbose: bool) -> dict:
    import contextlib
    import io

    from pycocotools.cocoeval import COCOeval

    if not results:
        return {"AP": 0.0, "AP50": 0.0, "AP75": 0.0, "AR": 0.0, "AR50": 0.0}
    with contextlib.redirect_stdout(io.StringIO()):
        dt = gt.loadRes(results)
        ev = COCOeval(gt, dt, "keypoints")
        ev.params.imgIds = img_ids
        ev.evaluate()
        ev.accumulate()
    if verbose:
        ev.summarize()
    else:
        with contextlib.redirect_stdout(io.StringIO()):
            ev.summarize()
    s = ev.stats
    return {"AP": round(float(s[0]), 4), "AP50": round(float(s[1]), 4), "AP75": round(float(s[2]), 4),
            "AR": round(float(s[5]), 4), "AR50": round(float(s[6]), 4)}


def coco_evaluate(model, annotations: str | Path, images: str | Path,
                  progress: Callable[[int, int], None] | None = None, verbose: bool = True) -> dict:
    """Run ``model`` on every image of a COCO keypoint annotation file; COCOeval keypoint stats.

    ``model`` is the live model; it runs once as :meth:`~.base.PoseModel.protocol_model`. Returns
    the protocol's {"AP", "AP50", "AP75", "AR", "AR50"} (COCOeval's table printed when
    ``verbose``), "live": the same for the people the live thresholds keep, with those thresholds,
    and "images", "detections", "model", "size", "mean_oks" (of the best match of each annotated
    person, protocol output).
    """
    import contextlib
    import io

    import cv2
    from pycocotools.coco import COCO

    annotations, images = Path(annotations), Path(images)
    if not annotations.is_file():
        raise FileNotFoundError(f"annotation file not found: {annotations}")
    if not images.is_dir():
        raise FileNotFoundError(f"image folder not found: {images}")
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            gt = COCO(str(annotations))
    except (ValueError, KeyError, TypeError, json.JSONDecodeError) as e:
        raise ValueError(f"{annotations}: not a COCO keypoint annotation file ({e})") from None
    img_ids = sorted(gt.getImgIds())
    if not img_ids:
        raise ValueError(f"{annotations}: no images")
    protocol = model.protocol_model()
    live = model.live_thresholds()
    results: list[dict] = []
    live_results: list[dict] = []
    oks_values: list[float] = []
    for n, img_id in enumerate(img_ids):
        meta = gt.loadImgs(img_id)[0]
        path = images / meta["file_name"]
        frame = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if frame is None:
            raise FileNotFoundError(f"image not found or unreadable: {path}")
        people = protocol(frame)
        results += coco_predictions(img_id, people, model.joint_set)
        live_results += coco_predictions(img_id, apply_thresholds(people, **live), model.joint_set)
        anns = gt.loadAnns(gt.getAnnIds(imgIds=[img_id], catIds=[1], iscrowd=None))
        oks_values += match_oks([to_coco17(p.keypoints, model.joint_set) for p in people], anns)
        if progress:
            progress(n + 1, len(img_ids))
    summary = {"model": model.name, "size": f"{model.size[0]}x{model.size[1]}", "images": len(img_ids),
               "detections": len(results),
               "mean_oks": round(float(np.mean(oks_values)), 4) if oks_values else None}
    stats = _cocoeval(gt, results, img_ids, verbose)
    live_stats = _cocoeval(gt, live_results, img_ids, False)
    return {**stats, **summary, "live": {**live_stats, "detections": len(live_results), **live}}
