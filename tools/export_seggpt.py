#!/usr/bin/env python3
"""Export SegGPT (Hugging Face `SegGptForImageSegmentation`) to ONNX for bridgeseg's seggpt backend.

One-time developer / user step, outside CI. Needs `pip install torch transformers onnx onnxscript
onnxruntime pillow` (about 6 GB with CUDA wheels; use a venv outside the repository).

    # the real model (downloads BAAI/seggpt-vit-large, ~1.5 GB, from the Hugging Face hub):
    python tools/export_seggpt.py --out seggpt-vit-large.onnx
    # a tiny randomly initialised SegGPT of the same architecture, plus golden data, for tests:
    python tools/export_seggpt.py --tiny-random

The ONNX graph has named inputs `pixel_values`, `prompt_pixel_values`, `prompt_masks`
(float32 [B, 3, 448, 448]) and output `pred_masks` (float32 [B, 3, 896, 448]) with a dynamic
batch B: row b pairs the (repeated) target with prompt b, and the model averages features over
the batch (feature ensemble, `embedding_type="semantic"`). bridgeseg always sends B >= 2
(a single prompt is sent twice): with B = 1 the HF ensemble guard still fires and mixes the
prompt and target streams.

Golden data (--tiny-random) is written beside the model in crates/seggpt/tests/fixtures/:
for each case the target and prompt images and masks as PNG, and, computed by PyTorch through
the HF PIL image processor, a subsample of the preprocessed target tensor, a subsample of the
raw prediction (bottom half of row 0) and the decoded class map at the target's size.
"""
import argparse
import json
import os

import numpy as np
import torch
from PIL import Image
from transformers import SegGptConfig, SegGptForImageSegmentation
from transformers.models.seggpt.image_processing_pil_seggpt import SegGptImageProcessorPil

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIXTURES = os.path.join(ROOT, "crates", "seggpt", "tests", "fixtures")
# bridgeseg's classes 0..8 are palette indices 1..9; palette index 0 (black) is "not annotated".
NUM_LABELS = 9


class Wrapper(torch.nn.Module):
    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, pixel_values, prompt_pixel_values, prompt_masks):
        out = self.model(
            pixel_values=pixel_values,
            prompt_pixel_values=prompt_pixel_values,
            prompt_masks=prompt_masks,
            feature_ensemble=True,
            embedding_type="semantic",
        )
        return out.pred_masks


def export(model, path):
    model.eval()
    w = Wrapper(model)
    dummy = tuple(torch.randn(2, 3, 448, 448) for _ in range(3))
    torch.onnx.export(
        w,
        dummy,
        path,
        input_names=["pixel_values", "prompt_pixel_values", "prompt_masks"],
        output_names=["pred_masks"],
        dynamic_axes={n: {0: "batch"} for n in ["pixel_values", "prompt_pixel_values", "prompt_masks", "pred_masks"]},
        opset_version=17,
        dynamo=False,
    )


def pattern(w, h, seed):
    """A deterministic RGB test image with gradients and blocks."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    img = np.stack([(x * 255 // max(w - 1, 1)), (y * 255 // max(h - 1, 1)), ((x // 17 + y // 13) % 2) * 200], -1)
    img = (img + rng.integers(0, 6, size=img.shape)).clip(0, 255).astype(np.uint8)
    return img


def classes(w, h, seed):
    """A class-id map (0..8 and 255 unannotated) with a few regions."""
    rng = np.random.default_rng(seed)
    m = np.full((h, w), 255, np.uint8)
    for k in range(6):
        x0, y0 = rng.integers(0, w - 10), rng.integers(0, h - 10)
        m[y0 : y0 + rng.integers(10, h // 2), x0 : x0 + rng.integers(10, w // 2)] = rng.integers(0, 9)
    return m


def golden(model):
    proc = SegGptImageProcessorPil()
    cases = [
        {"name": "case0", "target": (640, 480), "prompts": [(640, 480)]},
        {"name": "case1", "target": (300, 200), "prompts": [(500, 400), (448, 448)]},
        {"name": "case2", "target": (448, 448), "prompts": [(448, 448), (320, 240), (200, 330)]},
    ]
    index = []
    for ci, case in enumerate(cases):
        d = os.path.join(FIXTURES, case["name"])
        os.makedirs(d, exist_ok=True)
        tw, th = case["target"]
        target = pattern(tw, th, 100 + ci)
        Image.fromarray(target).save(os.path.join(d, "target.png"))
        prompts, masks = [], []
        for pi, (pw, ph) in enumerate(case["prompts"]):
            img = pattern(pw, ph, 200 + 10 * ci + pi)
            cls = classes(pw, ph, 300 + 10 * ci + pi)
            Image.fromarray(img).save(os.path.join(d, f"prompt{pi}.png"))
            Image.fromarray(cls).save(os.path.join(d, f"prompt{pi}_mask.png"))
            prompts.append(img)
            # palette index = class + 1; unannotated -> 0 (black)
            masks.append(np.where(cls == 255, 0, cls.astype(np.int64) + 1))
        if len(prompts) == 1:
            prompts, masks = prompts * 2, masks * 2
        b = len(prompts)
        inputs = proc(images=[target] * b, prompt_images=prompts, prompt_masks=masks, num_labels=NUM_LABELS, return_tensors="pt")
        with torch.no_grad():
            pred = Wrapper(model)(inputs["pixel_values"], inputs["prompt_pixel_values"], inputs["prompt_masks"])
        seg = proc.post_process_semantic_segmentation(type("O", (), {"pred_masks": pred})(), target_sizes=[(th, tw)] * b, num_labels=NUM_LABELS)[0]
        np.save(os.path.join(d, "pixel_values_sub4.npy"), inputs["pixel_values"][0, :, ::4, ::4].numpy().astype(np.float32))
        np.save(os.path.join(d, "prompt_masks_sub4.npy"), inputs["prompt_masks"][0, :, ::4, ::4].numpy().astype(np.float32))
        np.save(os.path.join(d, "pred_bottom_sub2.npy"), pred[0, :, 448:, :][:, ::2, ::2].numpy().astype(np.float32))
        Image.fromarray(seg.numpy().astype(np.uint8)).save(os.path.join(d, "decoded.png"))
        if ci == 0:
            # A random model predicts one colour everywhere; to check decoding on a real
            # multi-class prediction, decode a crafted one: the prompt's palette image plus noise.
            crafted = inputs["prompt_masks"][:1].clone() + 0.05 * torch.from_numpy(np.random.default_rng(5).standard_normal((1, 3, 448, 448)).astype(np.float32))
            fake = torch.cat([torch.zeros_like(crafted), crafted], dim=2)
            seg2 = proc.post_process_semantic_segmentation(type("O", (), {"pred_masks": fake})(), target_sizes=[(th, tw)], num_labels=NUM_LABELS)[0]
            np.save(os.path.join(d, "crafted_bottom.npy"), crafted[0].numpy())
            Image.fromarray(seg2.numpy().astype(np.uint8)).save(os.path.join(d, "crafted_decoded.png"))
        index.append({"name": case["name"], "target": [tw, th], "prompts": len(case["prompts"]), "batch": b})
    with open(os.path.join(FIXTURES, "golden.json"), "w") as f:
        json.dump({"num_labels": NUM_LABELS, "cases": index, "torch": torch.__version__}, f, indent=1)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="BAAI/seggpt-vit-large", help="Hugging Face model id or local directory")
    ap.add_argument("--out", default="seggpt.onnx", help="output ONNX file (real model)")
    ap.add_argument("--tiny-random", action="store_true", help="export a tiny random SegGPT and golden data to crates/seggpt/tests/fixtures")
    a = ap.parse_args()
    if a.tiny_random:
        torch.manual_seed(0)
        cfg = SegGptConfig(
            hidden_size=32,
            num_hidden_layers=4,
            num_attention_heads=2,
            mlp_dim=64,
            decoder_hidden_size=16,
            intermediate_hidden_state_indices=[1, 2, 3],
            merge_index=0,
        )
        model = SegGptForImageSegmentation(cfg).eval()
        os.makedirs(FIXTURES, exist_ok=True)
        # Golden data first: tracing for export leaves the PyTorch module computing slightly
        # differently afterwards (1e-3 on this model), while the exported graph matches the
        # pristine module to 5e-7.
        golden(model)
        export(model, os.path.join(FIXTURES, "seggpt-tiny.onnx"))
        print(f"wrote {FIXTURES}")
    else:
        model = SegGptForImageSegmentation.from_pretrained(a.model).eval()
        export(model, a.out)
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
