"""Portrait test images with ground truth, cut from landscape COCO images.

For every annotated person, a 3:4 portrait window of the image's full height is centred on the
person's box (clamped to the image): the person stands in it whole, and the people beside them are
cut by the window's edges as in a crowded portrait frame. The annotations follow the window:
joints outside it become unlabelled (v = 0), boxes are clipped, and a cut person's area shrinks
with the part of its box left inside (COCO's area is the segmentation's; this keeps OKS's scale
for the whole people and approximates it for the cut ones). People with no labelled joint left
are unannotated (num_keypoints 0, which COCOeval ignores).
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

ASPECT = 3 / 4   # width / height of the windows


def windows(image: dict, annotations: list[dict]) -> list[tuple[int, int]]:
    """(x0, x1) of one portrait window per annotated person of ``image``, duplicates dropped."""
    w, h = image["width"], image["height"]
    cw = int(round(h * ASPECT))
    if cw >= w:
        return []
    out = []
    for a in annotations:
        if a["image_id"] != image["id"] or not a.get("num_keypoints"):
            continue
        bx, _, bw, _ = a["bbox"]
        x0 = int(round(min(max(bx + bw / 2 - cw / 2, 0), w - cw)))
        if (x0, x0 + cw) not in out:
            out.append((x0, x0 + cw))
    return out


def crop_annotation(a: dict, x0: int, x1: int, height: int) -> dict:
    kp = np.array(a["keypoints"], dtype=np.float64).reshape(17, 3)
    inside = (kp[:, 0] >= x0) & (kp[:, 0] < x1) & (kp[:, 2] > 0)
    kp[:, 0] -= x0
    kp[~inside] = 0
    bx, by, bw, bh = a["bbox"]
    cx0, cx1 = max(bx, x0), min(bx + bw, x1)
    kept = max(cx1 - cx0, 0.0) / bw if bw > 0 else 0.0
    out = dict(a, keypoints=[round(float(v), 2) for v in kp.reshape(-1)], num_keypoints=int(inside.sum()),
               bbox=[round(cx0 - x0, 2), by, round(max(cx1 - cx0, 0.0), 2), bh], area=a["area"] * kept)
    out.pop("segmentation", None)
    return out


def build(annotation_file: Path, image_dir: Path, out_dir: Path) -> Path:
    """Write the portrait images and their ``portrait.json`` into ``out_dir``; returns the JSON's path."""
    gt = json.loads(Path(annotation_file).read_text())
    out_dir.mkdir(parents=True, exist_ok=True)
    images, anns = [], []
    for im in gt["images"]:
        frame = cv2.imread(str(Path(image_dir) / im["file_name"]))
        for k, (x0, x1) in enumerate(windows(im, gt["annotations"])):
            new_id = im["id"] * 100 + k
            name = f"{Path(im['file_name']).stem}_portrait{k}.png"
            cv2.imwrite(str(out_dir / name), frame[:, x0:x1])
            images.append({"id": new_id, "file_name": name, "width": x1 - x0, "height": im["height"]})
            for a in gt["annotations"]:
                if a["image_id"] != im["id"]:
                    continue
                c = crop_annotation(a, x0, x1, im["height"])
                if c["bbox"][2] <= 0:
                    continue
                anns.append(dict(c, id=len(anns) + 1, image_id=new_id))
    path = out_dir / "portrait.json"
    path.write_text(json.dumps({"images": images, "annotations": anns, "categories": gt["categories"]}))
    return path
