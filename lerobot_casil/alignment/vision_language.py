"""The paper's aligner: score every demo frame against every prior text with a CLIP-style model.

Frames and texts are embedded by a vision-language model from `transformers` (any checkpoint whose model has
`get_image_features` and `get_text_features`: CLIP, SigLIP, ...; a Hub id or a local folder), the frame-by-text
cosine similarities are standardised per text over the episode (so a text that is close to every frame does
not win everywhere), and the monotonic DP (`monotonic.py`) picks the ordered segmentation with the highest
summed similarity. The paper takes, per text, the frame of highest similarity; the DP is the same score under
the constraint that skills come in the prior order and each gets at least one frame.

Images come from the dataset, every frame decoded once (`lerobot_casil.camera_frames`): `image` features from
the parquet files, `video` features episode by episode through LeRobot's own video decoder.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from .monotonic import AlignmentError, monotonic_align
from .registry import DEFAULT_CLIP_MODEL, register_aligner

logger = logging.getLogger(__name__)


def pick_camera(features: dict, camera: str | None) -> str:
    """The image feature to align on: `camera` if given (checked), else the dataset's first camera."""
    cams = [k for k, v in features.items() if k.startswith("observation.image") and v["dtype"] in ("image", "video")]
    if camera is not None:
        if camera not in cams:
            raise AlignmentError(f"Camera {camera!r} is not an image feature of the dataset (cameras: {cams}).")
        return camera
    if not cams:
        raise AlignmentError(
            "The 'clip' aligner needs camera images, and the dataset has no observation.image* feature. "
            "Record images (casil-collect --images) or use an aligner that needs none (hierarchical_hmm, the default)."
        )
    return cams[0]


def load_episode_images(root: str | Path, camera: str, repo_id: str = "local/alignment") -> dict:
    """{episode_index: (T, H, W, 3) uint8 frames of `camera`, sorted by frame_index}, each decoded once (image
    or video feature)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from lerobot_casil.camera_frames import episode_frames

    meta = LeRobotDatasetMetadata(repo_id, root=Path(root))
    return {ep: frames.permute(0, 2, 3, 1).numpy() for ep, _, frames in episode_frames(meta, camera)}


class VisionLanguageScorer:
    """Embeds frames and texts with one CLIP-style checkpoint (loaded once) and scores them."""

    def __init__(self, name_or_path: str = DEFAULT_CLIP_MODEL, batch_size: int = 64):
        import torch
        from transformers import AutoModel, AutoProcessor

        try:
            self.processor = AutoProcessor.from_pretrained(name_or_path)
            self.model = AutoModel.from_pretrained(name_or_path).eval()
        except OSError as e:
            raise OSError(
                f"Could not load the vision-language model {name_or_path!r} for the 'clip' aligner ({e}). Pass "
                "--policy.alignment_model=<Hub id or local folder of a CLIP/SigLIP checkpoint>; offline, download "
                "it elsewhere and point at the folder."
            ) from e
        if not (hasattr(self.model, "get_image_features") and hasattr(self.model, "get_text_features")):
            raise ValueError(f"{name_or_path!r} is not a CLIP-style model (no get_image_features/get_text_features).")
        self.torch = torch
        self.batch_size = batch_size

    def _unit(self, x):
        if not isinstance(x, self.torch.Tensor):  # some versions return a model output
            x = x.pooler_output
        return self.torch.nn.functional.normalize(x.float(), dim=-1)

    def embed_texts(self, texts: list[str]) -> np.ndarray:
        with self.torch.inference_mode():
            enc = self.processor(text=texts, return_tensors="pt", padding=True, truncation=True)
            enc = {k: v for k, v in enc.items() if k in ("input_ids", "attention_mask")}
            return self._unit(self.model.get_text_features(**enc)).numpy()

    def embed_frames(self, frames: np.ndarray) -> np.ndarray:
        out = []
        with self.torch.inference_mode():
            for i in range(0, len(frames), self.batch_size):
                enc = self.processor(images=list(frames[i : i + self.batch_size]), return_tensors="pt")
                out.append(self._unit(self.model.get_image_features(pixel_values=enc["pixel_values"])).numpy())
        return np.concatenate(out)

    def scores(self, frames: np.ndarray, text_emb: np.ndarray) -> np.ndarray:
        """(T, K) cosine similarities, standardised per text over the episode's frames."""
        sim = self.embed_frames(frames) @ text_emb.T
        return (sim - sim.mean(0)) / (sim.std(0) + 1e-6)


def clip_align(
    episode_frames: list[np.ndarray], texts: list[str], scorer: VisionLanguageScorer
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Segment each episode's frames into the ordered `texts`; returns (starts, score matrices)."""
    text_emb = scorer.embed_texts(texts)
    starts, scores = [], []
    for frames in episode_frames:
        s = scorer.scores(frames, text_emb)
        starts.append(monotonic_align(s))
        scores.append(s)
    return starts, scores


@register_aligner
class ClipAligner:
    name = "clip"

    def __init__(self, root, features, options):
        self.root, self.features = root, features
        self.camera = pick_camera(features, options.camera)
        self.alignment_model = options.alignment_model
        self._images = self._scorer = None  # loaded on the first `align`, i.e. only when the cache misses

    def cache_settings(self, episode_ids):
        return {"alignment_model": self.alignment_model, "camera": self.camera}

    def align(self, task, skills):
        if self._images is None:
            self._images = load_episode_images(self.root, self.camera)
            self._scorer = VisionLanguageScorer(self.alignment_model)
        return clip_align([self._images[ep] for ep in task.episode_ids], skills, self._scorer)
