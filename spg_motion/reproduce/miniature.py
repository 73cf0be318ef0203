"""``python -m spg_motion.reproduce miniature DIR --upstream mdm``: a miniature of an upstream's inputs, to run its evaluation scripts end to end here.

The miniature is what an upstream's evaluation scripts read, in the upstream's own formats and
paths, at the smallest sizes the scripts accept, with random numbers in it:

- data: HumanML3D (``new_joint_vecs``, ``texts`` with POS tags and segment captions, ``Mean.npy`` /
  ``Std.npy``, ``test.txt``: 110 motions x 3 captions = 330 test entries, as the scripts need more than
  300 for Diversity), KIT-ML the same at 251 features, HumanAct12 (``humanact12poses.pkl``: 64 takes,
  12 actions; the unconstrained metrics' 1001 reference motions), GloVe vectors of the captions' words;
- networks with random weights of the released architectures, built by the upstream's own classes
  and saved the way the upstream saves its own: the T2M evaluators (``finest.tar``), the HumanAct12
  recogniser (``humanact12_gru.tar``), the unconstrained metrics' STGCN, and the generators (MDM
  ``trans_enc`` at latent 64, 2 layers, 5 diffusion steps; GMD's UNet at latent 32, 100 steps, with ``args.json``) at the paths the
  tables use by default;
- SMPL (``SMPL_NEUTRAL.pkl`` as plain arrays of the real shapes, ``J_regressor_extra.npy``);
- stand-ins where the weights or models cannot be had here: ``clip`` (OpenAI's CLIP text encoder,
  whose weights download from OpenAI: a hashed-word embedding with CLIP's call signatures) and
  ``spacy`` (imported by the data loaders, never called in evaluation), as packages at the top of the
  checkout, ahead of anything installed.

It writes into DIR (a patched copy of the checkout: ``spg-patch apply NAME DIR --compare``), refuses
to overwrite any file, and records what it wrote in ``SPG_MINIATURE.json``, which makes
``reproduce run`` say that its numbers mean nothing. The networks are built in the upstream's
environment (``--python``): this module runs there as ``python -m spg_motion.reproduce.miniature
NAME DIR`` with DIR on the path.
"""

import json
import os
import pickle
import subprocess
import sys
from typing import Dict, List

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MARKER = "SPG_MINIATURE.json"
SEED = 0
MOTIONS = 110  # x 3 captions = 330 test entries (> 300: calculate_diversity's assert)
ACTIONS = 12  # HumanAct12
UESTC_ACTIONS = 40
TAKES = (
    64  # one batch of 64 (gru_eval.py reshapes every processed batch to its batch size)
)
REFERENCE = 1001  # the unconstrained metrics draw 1000 without replacement (kid.py)
STEPS = 5  # the MDM generators' diffusion steps (args.json diffusion_steps; the sampling cost)
WORDS = (
    "a person walks forward slowly and then turns left "
    "someone runs in a circle while waving the right hand "
    "the man jumps up twice kicks with his left leg and sits down "
    "a woman raises both arms above her head then crouches"
).split()
POS = {
    "a": "DET",
    "the": "DET",
    "person": "NOUN",
    "someone": "PRON",
    "man": "NOUN",
    "woman": "NOUN",
    "walks": "VERB",
    "runs": "VERB",
    "jumps": "VERB",
    "kicks": "VERB",
    "sits": "VERB",
    "raises": "VERB",
    "turns": "VERB",
    "crouches": "VERB",
    "waving": "VERB",
    "forward": "ADV",
    "left": "ADV",
    "right": "ADV",
    "up": "ADV",
    "down": "ADV",
    "hand": "NOUN",
    "leg": "NOUN",
    "arms": "NOUN",
    "head": "NOUN",
    "slowly": "ADV",
    "then": "ADV",
    "twice": "ADV",
    "and": "CCONJ",
    "while": "ADP",
    "in": "ADP",
    "with": "ADP",
    "above": "ADP",
    "circle": "NOUN",
    "his": "PRON",
    "her": "PRON",
    "both": "DET",
}

CLIP_STUB = '''"""Stand-in for OpenAI's CLIP, written by spg_motion.reproduce.miniature: its weights cannot be had here.

``load`` returns a text encoder with CLIP's call signatures (``encode_text(tokens [n, 77]) -> [n, 512]``,
``dtype``, ``eval``, ``parameters``): a fixed random embedding of hashed word ids, mean-pooled over the
tokens, so that different captions give different embeddings. ``tokenize`` gives word ids (0 = padding).
It is part of a miniature whose numbers mean nothing; never use it for real results.
"""

import zlib

import torch
from torch import nn

from . import model  # noqa: F401  (clip.model.convert_weights)

VOCAB = 4096


class TextEncoder(nn.Module):
    def __init__(self, width=512):
        super().__init__()
        g = torch.Generator().manual_seed(0)
        self.embedding = nn.Parameter(torch.randn(VOCAB, width, generator=g) * 0.2)
        self.dtype = torch.float32

    def encode_text(self, tokens):
        mask = (tokens != 0).float()[..., None]
        emb = self.embedding[tokens.long() % VOCAB] * mask
        return emb.sum(1) / mask.sum(1).clamp(min=1.0)


def load(name, device="cpu", jit=False, download_root=None):
    return TextEncoder().to(device), None


def tokenize(texts, context_length=77, truncate=False):
    if isinstance(texts, str):
        texts = [texts]
    out = torch.zeros(len(texts), context_length, dtype=torch.long)
    for i, text in enumerate(texts):
        ids = [1 + zlib.crc32(w.encode()) % (VOCAB - 1) for w in text.lower().split()]
        if len(ids) > context_length and not truncate:
            raise RuntimeError("Input %r is too long for context length %d" % (text, context_length))
        ids = ids[:context_length]
        out[i, : len(ids)] = torch.tensor(ids, dtype=torch.long)
    return out
'''
CLIP_MODEL_STUB = '''"""Stand-in for clip.model (spg_motion.reproduce.miniature): convert_weights leaves the stand-in as it is."""


def convert_weights(model):
    return model
'''
SPACY_STUB = '''"""Stand-in for spaCy, written by spg_motion.reproduce.miniature: the data loaders import it, evaluation never calls it."""


def load(name, *args, **kwargs):
    raise RuntimeError("spacy is a stand-in in this miniature: %s cannot be loaded" % name)
'''


def _write(top: str, rel: str, data, written: List[str]) -> str:
    """Write bytes, text, a numpy array (.npy) or a pickle (.pkl) at top/rel; never over an existing file."""
    path = os.path.join(top, rel)
    if os.path.exists(path):
        raise FileExistsError("%s exists: the miniature never overwrites a file" % path)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    if rel.endswith(".npy"):
        np.save(path, data)
    elif rel.endswith(".pkl"):
        with open(path, "wb") as f:
            pickle.dump(data, f)
    else:
        with open(path, "w" if isinstance(data, str) else "wb") as f:
            f.write(data)
    written.append(rel)
    return path


def smooth_noise(
    rng: np.random.RandomState, frames: int, dims: int, width: int = 9
) -> np.ndarray:
    """Low-pass Gaussian noise [frames, dims] with unit std along time (a moving average of white noise)."""
    x = rng.randn(frames + width - 1, dims)
    k = np.ones(width) / width
    y = np.stack([np.convolve(x[:, d], k, mode="valid") for d in range(dims)], 1)
    return y / y.std(0, keepdims=True)


def caption(rng: np.random.RandomState) -> str:
    """One caption 'text#word/POS ...#f#t' without the tags (the caller adds them)."""
    words = [WORDS[i] for i in rng.choice(len(WORDS), rng.randint(5, 12))]
    return " ".join(words)


def tagged(text: str) -> str:
    """HumanML3D's token field: word/POS for every word (spaCy's POS tags; no '_', the loaders join tokens with it)."""
    return " ".join("%s/%s" % (w, POS.get(w, "OTHER")) for w in text.split())


def text_dataset(
    top: str, folder: str, dims: int, mean_file: str, written: List[str]
) -> None:
    """MOTIONS motions of HumanML3D's layout under dataset/folder, each with a whole caption and two 2.5 s segments."""
    rng = np.random.RandomState(SEED)
    mean = np.load(os.path.join(top, "dataset", mean_file + "_mean.npy"))
    std = np.load(os.path.join(top, "dataset", mean_file + "_std.npy"))
    names, feats = [], []
    for i in range(MOTIONS):
        name = "%06d" % i
        frames = rng.randint(120, 196)
        motion = (mean + std * 0.5 * smooth_noise(rng, frames, dims)).astype(np.float32)
        _write(
            top, "dataset/%s/new_joint_vecs/%s.npy" % (folder, name), motion, written
        )
        lines = []
        for f, t in ((0.0, 0.0), (0.0, 2.5), (2.5, 5.0)):
            text = caption(rng)
            lines.append("%s#%s#%s#%s" % (text, tagged(text), f, t))
        _write(
            top,
            "dataset/%s/texts/%s.txt" % (folder, name),
            "\n".join(lines) + "\n",
            written,
        )
        names.append(name)
        feats.append(motion)
    allf = np.concatenate(feats)
    _write(top, "dataset/%s/Mean.npy" % folder, allf.mean(0), written)
    _write(top, "dataset/%s/Std.npy" % folder, allf.std(0) + 1e-6, written)
    for split in ("test", "train", "val"):
        _write(
            top, "dataset/%s/%s.txt" % (folder, split), "\n".join(names) + "\n", written
        )


def glove(top: str, written: List[str]) -> None:
    """glove/our_vab_{data.npy, words.pkl, idx.pkl}: the captions' words plus unk / sos / eos, random 300-d vectors."""
    words = sorted(set(WORDS)) + ["unk", "sos", "eos"]
    rng = np.random.RandomState(SEED + 1)
    _write(
        top,
        "glove/our_vab_data.npy",
        rng.randn(len(words), 300).astype(np.float32),
        written,
    )
    _write(top, "glove/our_vab_words.pkl", words, written)
    _write(top, "glove/our_vab_idx.pkl", {w: i for i, w in enumerate(words)}, written)


SMPL_PARENTS = [
    -1,
    0,
    0,
    0,
    1,
    2,
    3,
    4,
    5,
    6,
    7,
    8,
    9,
    9,
    9,
    12,
    13,
    14,
    16,
    17,
    18,
    19,
    20,
    21,
]


def smpl(top: str, written: List[str]) -> None:
    """body_models/smpl: SMPL_NEUTRAL.pkl as plain arrays of SMPL's shapes (6890 vertices), J_regressor_extra.npy."""
    rng = np.random.RandomState(SEED + 2)
    v = 6890

    def rows(n, m):
        a = rng.rand(n, m)
        return a / a.sum(1, keepdims=True)

    model = dict(
        v_template=rng.randn(v, 3) * 0.3,
        shapedirs=rng.randn(v, 3, 10) * 0.01,
        posedirs=rng.randn(v, 3, 207) * 0.01,
        J_regressor=rows(24, v),
        weights=rows(v, 24),
        kintree_table=np.array([SMPL_PARENTS, list(range(24))], dtype=np.int64),
        f=rng.randint(0, v, size=(13776, 3)).astype(np.int64),
    )
    _write(top, "body_models/smpl/SMPL_NEUTRAL.pkl", model, written)
    _write(top, "body_models/smpl/J_regressor_extra.npy", rows(9, v), written)


def humanact12(top: str, written: List[str]) -> None:
    """HumanAct12Poses: TAKES takes of 60-90 frames (axis-angle poses, joints), 12 actions; the unconstrained reference joints."""
    rng = np.random.RandomState(SEED + 3)
    poses, joints, ys = [], [], []
    for i in range(TAKES):
        frames = rng.randint(60, 90)
        poses.append((0.3 * smooth_noise(rng, frames, 72)).astype(np.float32))
        joints.append(
            (0.1 * smooth_noise(rng, frames, 72))
            .reshape(frames, 24, 3)
            .astype(np.float32)
        )
        ys.append(i % ACTIONS)
    _write(
        top,
        "dataset/HumanAct12Poses/humanact12poses.pkl",
        {"poses": poses, "joints3D": joints, "y": ys},
        written,
    )
    ref = 0.3 * rng.randn(REFERENCE, 16, 3, 60).astype(np.float32)
    _write(
        top,
        "dataset/HumanAct12Poses/humanact12_unconstrained_modi_struct.npy",
        ref,
        written,
    )


def uestc(top: str, written: List[str]) -> None:
    """dataset/uestc in uestc.py's layout: TAKES training takes (subjects 1, 2) and TAKES test takes
    (subjects 3, 4), front view (side 1: no rotation), 40 actions; VIBE's poses, joints and the cached
    global translation; body_models/smpl/kintree_table.pkl for the STGCN recogniser's SMPL graph.
    """
    rng = np.random.RandomState(SEED + 4)
    names, frames, poses, joints, trans = [], [], [], [], []
    for i in range(2 * TAKES):
        subject = (1, 2)[i % 2] if i < TAKES else (3, 4)[i % 2]
        names.append("a%d_d1_p%03d_c1_color.avi" % (i % UESTC_ACTIONS, subject))
        n = rng.randint(60, 90)
        frames.append(str(n))
        poses.append((0.3 * smooth_noise(rng, n, 72)).astype(np.float32))
        joints.append(
            (0.1 * smooth_noise(rng, n, 49 * 3)).reshape(n, 49, 3).astype(np.float32)
        )
        trans.append((0.05 * np.cumsum(smooth_noise(rng, n, 3), 0)).astype(np.float32))
    _write(top, "dataset/uestc/info/names.txt", "\n".join(names) + "\n", written)
    _write(
        top, "dataset/uestc/info/num_frames_min.txt", "\n".join(frames) + "\n", written
    )
    classes = "\n".join("action %d" % a for a in range(UESTC_ACTIONS)) + "\n"
    _write(top, "dataset/uestc/info/action_classes.txt", classes, written)
    vibe = {
        "pose": poses,
        "joints3d": joints,
        "orig_cam": [np.zeros((len(p), 4)) for p in poses],
    }
    _write(top, "dataset/uestc/vibe_cache_refined.pkl", vibe, written)
    _write(top, "dataset/uestc/globtrans_usez.pkl", trans, written)
    kintree = np.array([SMPL_PARENTS, list(range(24))], dtype=np.int64)
    _write(top, "body_models/smpl/kintree_table.pkl", kintree, written)


def stubs(top: str, written: List[str]) -> None:
    """The clip and spacy stand-ins, as packages at the top of the checkout."""
    _write(top, "clip/__init__.py", CLIP_STUB, written)
    _write(top, "clip/model.py", CLIP_MODEL_STUB, written)
    _write(top, "spacy/__init__.py", SPACY_STUB, written)


def _save(top: str, rel: str, obj, written: List[str]) -> None:
    """torch.save obj at top/rel (never over an existing file)."""
    import torch

    path = os.path.join(top, rel)
    if os.path.exists(path):
        raise FileExistsError("%s exists: the miniature never overwrites a file" % path)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    torch.save(obj, path)
    written.append(rel)


def evaluators(
    top: str, written: List[str], datasets=(("t2m", 263), ("kit", 251))
) -> None:
    """The T2M evaluators' finest.tar (evaluator_wrapper.py's sizes), random weights, by the tree's own classes."""
    from data_loaders.humanml.networks.modules import (
        MotionEncoderBiGRUCo,
        MovementConvEncoder,
        TextEncoderBiGRUCo,
    )
    from data_loaders.humanml.utils.word_vectorizer import POS_enumerator

    for folder, dims in datasets:
        nets = dict(
            movement_encoder=MovementConvEncoder(dims - 4, 512, 512),
            text_encoder=TextEncoderBiGRUCo(300, len(POS_enumerator), 512, 512, "cpu"),
            motion_encoder=MotionEncoderBiGRUCo(512, 1024, 512, "cpu"),
        )
        ckpt = {k: v.state_dict() for k, v in nets.items()}
        ckpt["epoch"] = 0
        _save(top, "%s/text_mot_match/model/finest.tar" % folder, ckpt, written)


def _parsed(parse, argv: List[str]):
    """parse() with sys.argv = argv (the upstreams' parsers read sys.argv)."""
    old, sys.argv = sys.argv, argv
    try:
        return parse()
    finally:
        sys.argv = old


def _generator(
    top: str, folder: str, name: str, args, model, ema: bool, written: List[str]
) -> None:
    """save/folder/{args.json, name} as the training scripts write them: vars(args) as json, the state
    dict without CLIP's weights, {'model', 'model_avg'} when the run keeps an average model.
    """
    rel = "save/%s/args.json" % folder
    _write(top, rel, json.dumps(vars(args), indent=4, sort_keys=True), written)
    sd = {
        k: v for k, v in model.state_dict().items() if not k.startswith("clip_model.")
    }
    _save(
        top,
        "save/%s/%s" % (folder, name),
        {"model": sd, "model_avg": sd} if ema else sd,
        written,
    )


def mdm_networks(top: str, written: List[str]) -> None:
    """MDM's evaluators, recognisers and generators, random weights, built by MDM's classes (run inside MDM's tree)."""
    import argparse

    import torch

    torch.manual_seed(SEED)
    evaluators(top, written)
    from eval.a2m.action2motion.models import MotionDiscriminator

    gru = MotionDiscriminator(72, 128, 2, device="cpu", output_size=ACTIONS)
    _save(
        top,
        "assets/actionrecognition/humanact12_gru.tar",
        {"model": gru.state_dict()},
        written,
    )
    from eval.unconstrained.models.stgcn import STGCN

    stgcn = STGCN(
        in_channels=3,
        num_class=12,
        graph_args={"layout": "openpose", "strategy": "spatial"},
        edge_importance_weighting=True,
        device="cpu",
    )
    _save(
        top,
        "assets/actionrecognition/humanact12_gru_modi_struct.pth.tar",
        stgcn.state_dict(),
        written,
    )
    from eval.a2m.recognition.models.stgcn import STGCN as RecognitionSTGCN

    uestc_net = RecognitionSTGCN(
        in_channels=6,
        num_class=UESTC_ACTIONS,
        graph_args={"layout": "smpl", "strategy": "spatial"},
        edge_importance_weighting=True,
        device="cpu",
    )
    _save(
        top,
        "assets/actionrecognition/uestc_rot6d_stgcn.tar",
        uestc_net.state_dict(),
        written,
    )

    from utils import parser_util
    from utils.model_util import create_model_and_diffusion

    small = ["--arch", "trans_enc", "--latent_dim", "64", "--layers", "2"]
    small += ["--diffusion_steps", str(STEPS), "--noise_schedule", "cosine"]
    for folder, name, flags, actions, ema in (
        (
            "humanml_trans_enc_512",
            "model000475000.pt",
            ["--dataset", "humanml"],
            1,
            True,
        ),
        ("kit_trans_enc_512", "model000400000.pt", ["--dataset", "kit"], 1, True),
        (
            "humanact12",
            "model000350000.pt",
            ["--dataset", "humanact12", "--cond_mask_prob", "0"],
            ACTIONS,
            False,  # eval_humanact12_uestc.py loads a flat state dict
        ),
        (
            "uestc",
            "model000950000.pt",
            ["--dataset", "uestc", "--cond_mask_prob", "0"],
            UESTC_ACTIONS,
            False,
        ),
        (
            "unconstrained",
            "model000450000.pt",
            ["--dataset", "humanact12", "--cond_mask_prob", "0", "--unconstrained"],
            ACTIONS,
            False,
        ),
    ):
        save_dir = os.path.join(top, "save", folder)
        args = _parsed(
            parser_util.train_args,
            ["train_mdm", "--save_dir", save_dir] + small + flags,
        )
        args.use_ema = ema
        data = argparse.Namespace(dataset=argparse.Namespace(num_actions=actions))
        model, _ = create_model_and_diffusion(args, data)
        _generator(top, folder, name, args, model, ema, written)


def build_mdm(top: str, written: List[str]) -> None:
    """Everything MDM's eval_humanml.py (HumanML3D, KIT) and eval_humanact12_uestc.py (HumanAct12, unconstrained) read."""
    stubs(top, written)
    text_dataset(top, "HumanML3D", 263, "t2m", written)
    text_dataset(top, "KIT-ML", 251, "kit", written)
    glove(top, written)
    smpl(top, written)
    humanact12(top, written)
    uestc(top, written)
    sys.path.insert(0, top)
    mdm_networks(top, written)


def build_gmd(top: str, written: List[str]) -> None:
    """Everything GMD's eval_humanml.py reads: HumanML3D (with GMD's shipped absolute-root statistics
    copied where the loader reads them), GloVe, SMPL, the evaluators and the released motion model's
    UNet (x0, absolute root, random projection) at latent 32, 100 DDIM-respaced steps.
    """
    import argparse

    import torch

    stubs(top, written)
    text_dataset(top, "HumanML3D", 263, "t2m", written)
    for stat in ("Mean_abs_3d.npy", "Std_abs_3d.npy"):
        dst = "dataset/HumanML3D/" + stat
        _write(
            top, dst, np.load(os.path.join(top, "dataset/HumanML3D_abs", stat)), written
        )
    glove(top, written)
    smpl(top, written)
    sys.path.insert(0, top)
    torch.manual_seed(SEED)
    evaluators(top, written, (("t2m", 263),))
    from configs import card
    from utils import parser_util
    from utils.model_util import create_model_and_diffusion

    folder = "unet_adazero_xl_x0_abs_proj10_fp16_clipwd_224"
    argv = ["train_gmd", "--save_dir", os.path.join(top, "save", folder)]
    argv += ["--latent_dim", "32", "--use_ddim"]
    args = _parsed(
        lambda: parser_util.train_args(base_cls=card.motion_abs_proj10_unet_adagn_xl),
        argv,
    )
    # a Tuple[float] field: HfArgumentParser cannot take it from argv
    args.dim_mults = (1.0, 1.0)
    data = argparse.Namespace(dataset=argparse.Namespace(num_actions=1))
    model, _ = create_model_and_diffusion(args, data)
    with torch.no_grad():  # unet_zero starts the last layers at 0: every sample would be the mean
        for n, p in model.named_parameters():
            if not n.startswith("clip_model.") and p.abs().sum() == 0:
                p.normal_(0.0, 0.05)
    _generator(top, folder, "model000500000.pt", args, model, True, written)


BUILDERS = {"mdm": build_mdm, "gmd": build_gmd}
TABLES = {
    "mdm": ("mdm-humanml3d", "mdm-kit", "mdm-a2m", "mdm-uestc", "mdm-unconstrained"),
    "gmd": ("gmd",),
}


def build(name: str, top: str) -> Dict[str, object]:
    """Write the miniature of upstream name into the checkout top (in the upstream's environment); its record."""
    for cache in (
        "dataset/t2m_test.npy",
        "dataset/kit_test.npy",
    ):  # MDM's parsed-split cache
        if os.path.exists(os.path.join(top, cache)):
            raise FileExistsError(
                "%s exists: MDM would read it instead of the miniature's data"
                % os.path.join(top, cache)
            )
    written = []  # type: List[str]
    try:
        BUILDERS[name](top, written)
    except BaseException:  # leave the checkout as it was
        for rel in reversed(written):
            os.remove(os.path.join(top, rel))
            folder = os.path.dirname(os.path.join(top, rel))
            while folder != top and not os.listdir(folder):
                os.rmdir(folder)
                folder = os.path.dirname(folder)
        raise
    record = dict(
        upstream=name,
        tables=list(TABLES[name]),
        seed=SEED,
        stand_ins=dict(
            clip="clip/: a hashed-word text encoder with CLIP's signatures (OpenAI's weights cannot be had here)",
            spacy="spacy/: imported by the data loaders, never called in evaluation",
        ),
        written=written,
        note="random weights and stand-in data: every number from this checkout means nothing",
    )
    _write(top, MARKER, json.dumps(record, indent=1) + "\n", [])
    return record


def main(a) -> int:
    """``reproduce miniature DIR --upstream NAME``: check DIR, then build in the upstream's interpreter."""
    from spg_motion.reproduce.__main__ import _patched
    from spg_motion.reproduce.tables import TABLES as ALL

    if a.upstream not in BUILDERS:
        raise ValueError(
            "--upstream: a miniature exists for %s, got %r"
            % (", ".join(sorted(BUILDERS)), a.upstream)
        )
    top = os.path.abspath(a.dir)
    why = _patched(ALL[TABLES[a.upstream][0]], top)
    if why:
        raise ValueError(why)
    if os.path.exists(os.path.join(top, MARKER)):
        raise ValueError("%s already holds a miniature (%s)" % (top, MARKER))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [top, ROOT] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])
    )
    p = subprocess.run(
        [a.python, "-m", "spg_motion.reproduce.miniature", a.upstream, top],
        cwd=top,
        env=env,
    )
    if p.returncode != 0:
        return p.returncode
    with open(os.path.join(top, MARKER)) as f:
        record = json.load(f)
    print(
        "miniature of %s in %s: %d files; tables %s (numbers from it mean nothing)"
        % (a.upstream, top, len(record["written"]), ", ".join(record["tables"]))
    )
    return 0


if __name__ == "__main__":
    rec = build(sys.argv[1], os.path.abspath(sys.argv[2]))
    print("wrote %d files" % len(rec["written"]))
