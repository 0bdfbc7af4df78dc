"""Offline text conditions (models/text.py): MiniLM token embeddings, truncation, CLIP errors, tag augmentation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.text import (TextEncoderConfig, augment_caption, augmented_captions, embed_captions,
                         load_text_encoder, split_tags)

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def minilm():
    """Loaded with every socket connection refused: the encoder must not need the network."""
    import socket

    def refuse(*a, **k):
        raise OSError("network disabled in this test")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(socket.socket, "connect", refuse)
        mp.setattr(socket.socket, "connect_ex", refuse)
        mp.setattr(socket, "create_connection", refuse)
        enc = load_text_encoder(TextEncoderConfig(encoder="minilm", max_tokens=16))
        enc.encode(["dress"])
    return enc


def test_minilm_loads_offline_and_gives_token_embeddings(minilm):
    assert minilm.dim == 384 and minilm.max_tokens == 16
    prompts = ["dress, a-line, mini length, cap sleeves", "pants"]
    emb = minilm.encode(prompts)
    B, L, C = emb.tokens.shape
    assert (B, C) == (2, 384) and emb.mask.shape == (2, L) and emb.pooled.shape == (2, 384)
    # [CLS] dress , a - line , mini length , cap sleeves [SEP] = 13 tokens; [CLS] pants [SEP] = 3
    assert emb.mask.sum(1).tolist() == [13, 3] and L == 13
    assert emb.truncated.tolist() == [False, False]
    torch.testing.assert_close(emb.pooled.norm(dim=1), torch.ones(2))
    # token-level: different words get different vectors (not one pooled vector repeated)
    t = emb.tokens[0, emb.mask[0]]
    cos = torch.nn.functional.cosine_similarity(t[:, None], t[None], dim=-1)
    assert cos[7, 10] < 0.95                                  # "mini" vs "cap"
    # the same text encodes to the same numbers, in any batch
    alone = minilm.encode(["pants"])
    torch.testing.assert_close(alone.tokens[0, :3], emb.tokens[1, :3], atol=1e-5, rtol=1e-4)
    # the sentence vectors rank a paraphrase above an unrelated caption
    p = minilm.encode(["a short dress with cap sleeves", "long trousers with a high waist"]).pooled
    assert float(emb.pooled[0] @ p[0]) > float(emb.pooled[0] @ p[1])


def test_minilm_truncation_flag(minilm):
    long = "dress, " + ", ".join(f"tag{i}" for i in range(40))
    emb = minilm.encode([long, "skirt, mini length"])
    assert emb.truncated.tolist() == [True, False]
    assert emb.tokens.shape[1] == 16 and emb.mask[0].all()


def test_embed_captions_cache_arrays(minilm):
    caps = ["dress, a-line", "top, cap sleeves, crew neck", "pants"]
    cache = embed_captions(minilm, caps, batch_size=2)
    assert cache["tokens"].dtype == np.float16 and cache["tokens"].shape[0] == 3
    assert cache["tokens"].shape[2] == 384 and cache["mask"].shape == cache["tokens"].shape[:2]
    assert cache["mask"].sum(1).tolist() == [7, 9, 3]            # "a-line" is 3 WordPieces
    assert not cache["tokens"][2, 3:].any()                    # padding of the short caption is zero


def test_clip_without_weights_is_one_line_error(tmp_path):
    missing = tmp_path / "open_clip_pytorch_model.bin"
    with pytest.raises(FileNotFoundError) as e:
        load_text_encoder(TextEncoderConfig(encoder="clip", clip_weights=str(missing)))
    msg = str(e.value)
    assert str(missing) in msg and "\n" not in msg
    with pytest.raises(ValueError, match="clip_weights"):
        load_text_encoder(TextEncoderConfig(encoder="clip"))
    with pytest.raises(ValueError, match="not one of"):
        TextEncoderConfig(encoder="bert")


def test_tag_dropout_keeps_category_and_is_seeded():
    cap = "dress, a-line, mini length, cap sleeves, v-neck, pleats"
    assert split_tags(" dress ,a-line,, mini length ") == ["dress", "a-line", "mini length"]
    outs = [augment_caption(cap, np.random.default_rng(s), drop_prob=0.5) for s in range(50)]
    assert all(o.split(", ")[0] == "dress" for o in outs)
    assert all(set(o.split(", ")[1:]) <= set(split_tags(cap)[1:]) for o in outs)
    n_rest = np.array([len(o.split(", ")) - 1 for o in outs])
    assert 1.5 < n_rest.mean() < 3.5                           # 5 tags, half dropped on average
    assert len(set(outs)) > 20                                 # dropped and shuffled differently
    assert augment_caption(cap, np.random.default_rng(3), 0.5) == augment_caption(cap, np.random.default_rng(3), 0.5)
    assert augment_caption(cap, np.random.default_rng(0), drop_prob=1.0) == "dress"
    kept = augment_caption(cap, np.random.default_rng(0), drop_prob=0.0, shuffle=False)
    assert kept == cap
    v = augmented_captions([cap, "pants, long"], variants=3, seed=1)
    assert v[0] == [cap, "pants, long"] and len(v) == 3 and all(x[1].startswith("pants") for x in v)
    assert v == augmented_captions([cap, "pants, long"], variants=3, seed=1)


def test_graded_tag_dropout_reaches_short_prompts():
    from models.text import variant_drop_probs

    assert variant_drop_probs(1, 0.2, 0.8) == [0.0]
    assert variant_drop_probs(2, 0.2, 0.8) == [0.0, 0.2]
    assert np.allclose(variant_drop_probs(5, 0.2, 0.8), [0.0, 0.2, 0.4, 0.6, 0.8])
    assert variant_drop_probs(4, 0.3) == [0.0, 0.3, 0.3, 0.3]                 # no max: one probability
    with pytest.raises(ValueError, match="drop_prob_max"):
        variant_drop_probs(4, 0.5, 0.2)
    tags = ", ".join(["dress"] + [f"tag {i}" for i in range(20)])
    v = augmented_captions([tags] * 40, variants=5, seed=0, drop_prob=0.2, drop_prob_max=0.8)
    kept = [np.mean([len(c.split(", ")) - 1 for c in row]) for row in v]   # tags kept per variant
    assert kept[0] == 20 and 14 < kept[1] < 18 and 2 < kept[4] < 6            # 20 * (1 - p_k) on average
    assert all(kept[k] > kept[k + 1] for k in range(4))
    assert v[:2] == augmented_captions([tags] * 40, variants=5, seed=0, drop_prob=0.2)[:2]   # p_1 = drop_prob
