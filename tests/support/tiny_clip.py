"""A tiny CLIP built and trained offline in a few seconds: four solid colours and four sentences naming them.

It stands in for a real checkpoint (`openai/clip-vit-base-patch32`, which cannot be downloaded here) to test
the 'clip' aligner's loading, embedding and scoring code end to end. Its vocabulary is one token per ASCII
character (no BPE merges), which CLIP's tokenizer accepts.
"""

from pathlib import Path

import numpy as np
import torch

COLOURS = {"red": (220, 30, 30), "green": (30, 200, 40), "blue": (30, 50, 220), "yellow": (230, 220, 30)}
TEXTS = [f"Paint the square {name}." for name in COLOURS]


def colour_frames(colour_ids: np.ndarray, size: int = 32, seed: int = 0) -> np.ndarray:
    """(T, size, size, 3) uint8 frames, each a solid colour of COLOURS plus pixel noise."""
    rng = np.random.default_rng(seed)
    rgb = np.array(list(COLOURS.values()), dtype=np.float64)[colour_ids]
    frames = rgb[:, None, None, :] + rng.normal(0, 20, (len(colour_ids), size, size, 3))
    return np.clip(frames, 0, 255).astype(np.uint8)


def _character_vocab() -> dict[str, int]:
    """One token per lower-case ASCII character, alone or ending a word (CLIP's BPE marks that with </w>)."""
    import string

    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    for c in string.ascii_lowercase + string.digits + string.punctuation:
        vocab[c] = len(vocab)
        vocab[c + "</w>"] = len(vocab)
    return vocab


def build_tiny_clip(folder: Path, steps: int = 150, seed: int = 0) -> Path:
    """Create, train (contrastively, on COLOURS vs TEXTS) and save a tiny CLIP with its processor to `folder`."""
    from transformers import CLIPConfig, CLIPImageProcessor, CLIPModel, CLIPProcessor, CLIPTokenizer

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tokenizer = CLIPTokenizer(vocab=_character_vocab(), merges=[])
    image_processor = CLIPImageProcessor(size={"shortest_edge": 32}, crop_size={"height": 32, "width": 32})
    processor = CLIPProcessor(image_processor=image_processor, tokenizer=tokenizer)
    torch.manual_seed(seed)
    config = CLIPConfig(
        text_config=dict(
            vocab_size=len(tokenizer),
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=1,
            num_attention_heads=2,
            max_position_embeddings=64,
            eos_token_id=tokenizer.eos_token_id,
            bos_token_id=tokenizer.bos_token_id,
            pad_token_id=tokenizer.eos_token_id,
        ),
        vision_config=dict(
            image_size=32,
            patch_size=8,
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=1,
            num_attention_heads=2,
        ),
        projection_dim=16,
    )
    model = CLIPModel(config)
    text = processor(text=TEXTS, return_tensors="pt", padding=True)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    for step in range(steps):
        ids = np.arange(len(TEXTS))
        frames = colour_frames(ids, seed=step + 1000 * seed)
        pixels = processor(images=list(frames), return_tensors="pt")["pixel_values"]
        out = model(
            input_ids=text["input_ids"], attention_mask=text["attention_mask"], pixel_values=pixels, return_loss=True
        )
        opt.zero_grad()
        out.loss.backward()
        opt.step()
    model.eval()
    model.save_pretrained(folder)
    processor.save_pretrained(folder)
    return folder
