"""A stand-in of the ``ram`` package of recognize-anything (github.com/xinyu1205/recognize-anything,
read at its main branch): the calls fastsmartway's RAM tagger makes, with the real signatures
and the real package's awkward behaviour:

- ``ram.models.ram_plus(pretrained='', **kwargs)`` / ``ram.models.ram(...)`` read
  ``kwargs['vit']`` (KeyError without it), print to stdout while loading ("vit: swin_l", a
  rule of dashes), and open the checkpoint (FileNotFoundError for a missing one);
- ``ram.get_transform(image_size=384)`` returns a transform of a PIL image to a tensor, on
  which the caller calls ``.unsqueeze(0).to(device)``;
- ``ram.inference_ram(image, model)`` returns ``(english, chinese)``, each the tags of the
  batch's first image joined by ``" | "`` (an empty string when nothing is recognised).

The model "recognises" from colour: a mostly red image is a "door | wall", a mostly green one
a "plant | floor | plant" (RAM never repeats a tag; the stand-in does, to be unkind), anything
else nothing.
"""

from __future__ import annotations

import sys
import types

import numpy as np


class _Tensor:
    def __init__(self, array, device="cpu"):
        self.array, self.device = array, device

    def unsqueeze(self, dim):
        return _Tensor(np.expand_dims(self.array, dim), self.device)

    def to(self, device):
        return _Tensor(self.array, device)


class _Model:
    def __init__(self, vit, image_size):
        self.vit, self.image_size, self.device, self.training = vit, image_size, "cpu", True
        self.calls = 0

    def eval(self):
        self.training = False
        return self

    def to(self, device):
        self.device = device
        return self

    def generate_tag(self, image):
        assert not self.training, "RAM tags in eval mode"
        assert image.array.shape == (1, 3, self.image_size, self.image_size)
        self.calls += 1
        mean = image.array[0].reshape(3, -1).mean(axis=1)
        if mean[0] > 0.5 and mean[1] < 0.3:
            return ["door | wall"], ["门 | 墙"]
        if mean[1] > 0.5 and mean[0] < 0.3:
            return ["plant | floor | plant"], ["植物 | 地板 | 植物"]
        return [""], [""]


def _builder(name):
    def build(pretrained="", **kwargs):
        vit = kwargs["vit"]  # the real builders index kwargs['vit']
        model = _Model(vit, kwargs.get("image_size", 384))
        if pretrained:
            print("--------------")
            print(pretrained)
            with open(pretrained, "rb") as handle:  # torch.load: FileNotFoundError if missing
                handle.read(1)
            print(f"load checkpoint from {pretrained}")
            print("vit:", vit)
        return model

    build.__name__ = name
    return build


def get_transform(image_size=384):
    def transform(image):
        rgb = image.convert("RGB").resize((image_size, image_size))
        array = np.asarray(rgb, dtype=np.float32).transpose(2, 0, 1) / 255.0
        return _Tensor(array)

    return transform


def inference_ram(image, model):
    tags, tags_chinese = model.generate_tag(image)
    return tags[0], tags_chinese[0]


def install(monkeypatch):
    """Put the stand-in where ``import ram`` finds it; returns the package."""
    package = types.ModuleType("ram")
    models = types.ModuleType("ram.models")
    models.ram_plus, models.ram = _builder("ram_plus"), _builder("ram")
    package.models = models
    package.get_transform, package.inference_ram = get_transform, inference_ram
    monkeypatch.setitem(sys.modules, "ram", package)
    monkeypatch.setitem(sys.modules, "ram.models", models)
    torch = types.ModuleType("torch")  # the device choice: no GPU here
    torch.cuda = types.SimpleNamespace(is_available=lambda: False)
    monkeypatch.setitem(sys.modules, "torch", torch)
    return package
