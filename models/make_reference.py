"""Write Ultralytics' own predictions on the test images, as the fixture our numpy pipeline must match.

Run once in the training venv, after exporting the ONNX files::

    .venv-train/bin/python models/make_reference.py

For each model (person, fire), input size (640, 320) and test image, this runs
``ultralytics.YOLO(<the committed .onnx>).predict`` with its defaults (conf 0.25, IoU
0.7) on the same pixels our runtime sees (decoded by Pillow, passed as a BGR array, so
JPEG-decoder differences are out of the comparison), and writes
``tests/perception/data/ultralytics_reference.json``. Rotated copies (``rot90`` k=1)
give people lying in the frame.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from models.ultra_env import MODELS_DIR, REPO, setup_offline, sha256

DATA = REPO / "tests" / "perception" / "data"
CASES = {
    "person": ["bus.jpg", "zidane.jpg", "drone_two_people.jpg"],
    "fire": sorted(str(p.relative_to(DATA)) for p in (DATA / "fire" / "images").glob("*.jpg")),
}
ROTATIONS = {"person": [0, 1], "fire": [0]}
ONNX = {"person": "yolo11n_pose.onnx", "fire": "fire_yolo11n.onnx"}


def main() -> int:
    setup_offline()
    # deferred: ultralytics is optional (the train extra); loads PIL only when needed
    import ultralytics
    from PIL import Image
    from ultralytics import YOLO

    out: dict[str, object] = {
        "ultralytics": ultralytics.__version__,
        "conf": 0.25,
        "iou": 0.7,
        "cases": [],
    }
    cases: list[dict[str, object]] = []
    for model, images in CASES.items():
        onnx = MODELS_DIR / ONNX[model]
        if not onnx.exists():
            print(f"skip {model}: {onnx} missing", file=sys.stderr)
            continue
        out[f"{model}_onnx_sha256"] = sha256(onnx)
        yolo = YOLO(str(onnx), task="pose" if model == "person" else "detect")
        for imgsz in (640, 320):
            for name in images:
                rgb = np.asarray(Image.open(DATA / name).convert("RGB"))
                for k in ROTATIONS[model]:
                    img = np.ascontiguousarray(np.rot90(rgb, k))
                    r = yolo.predict(
                        img[..., ::-1].copy(), imgsz=imgsz, conf=0.25, iou=0.7, verbose=False
                    )[0]
                    dets = []
                    for i in range(len(r.boxes)):
                        d: dict[str, object] = {
                            "cls": int(r.boxes.cls[i]),
                            "conf": float(r.boxes.conf[i]),
                            "box_xyxy": [float(v) for v in r.boxes.xyxy[i]],
                        }
                        if r.keypoints is not None:
                            d["keypoints"] = r.keypoints.data[i].tolist()
                        dets.append(d)
                    cases.append(
                        {
                            "model": model,
                            "imgsz": imgsz,
                            "image": name,
                            "rot90": k,
                            "input_hw": list(r.orig_shape),
                            "detections": dets,
                        }
                    )
    out["cases"] = cases
    (DATA / "ultralytics_reference.json").write_text(json.dumps(out, indent=1) + "\n")
    print(f"{len(cases)} cases -> {DATA / 'ultralytics_reference.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
