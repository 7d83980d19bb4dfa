"""Monodepth2's networks in torch.nn, with Monodepth2's exact state-dict keys.

Written from the architecture description (Godard et al., "Digging Into
Self-Supervised Monocular Depth Estimation", ICCV 2019), not copied from the
Monodepth2 repository.  Used by ``scripts/import_monodepth2.py`` (to know the
expected keys and shapes of a checkpoint) and by
``test/python/monodepth2_reference.py`` (to make reference outputs for the
C++ port).

State-dict keys:

* ``ResnetEncoder``: ``encoder.<torchvision resnet key>``, e.g.
  ``encoder.conv1.weight``, ``encoder.layer1.0.bn1.running_mean``,
  ``encoder.fc.weight`` (fc is never run).
* ``DepthDecoder``: ``decoder.<i>.conv.conv.{weight,bias}`` for the ten
  ConvBlocks (i = 0..9: upconv (4,0), (4,1), (3,0), ..., (0,1)) and
  ``decoder.<10+s>.conv.{weight,bias}`` for dispconv s = 0..3.
* ``PoseDecoder``: ``net.<0..3>.{weight,bias}`` (squeeze, pose0..2).
"""

from collections import OrderedDict

import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision

__all__ = ["ResnetEncoder", "Conv3x3", "ConvBlock", "DepthDecoder",
           "PoseDecoder", "disp_to_depth", "num_ch_enc_for", "upsample"]


def num_ch_enc_for(num_layers):
    """Channels of the five encoder outputs f0..f4."""
    if num_layers not in (18, 34, 50):
        raise ValueError("num_layers must be 18, 34 or 50, got %r" % (num_layers,))
    ch = [64, 64, 128, 256, 512]
    if num_layers > 34:
        ch = [ch[0]] + [c * 4 for c in ch[1:]]
    return ch


class ResnetEncoder(nn.Module):
    """torchvision ResNet trunk returning the five feature maps f0..f4.

    ``num_input_images`` = 2 makes the pose encoder (6 input channels: two RGB
    frames concatenated on the channel axis).
    """

    def __init__(self, num_layers=18, num_input_images=1):
        super().__init__()
        self.num_ch_enc = num_ch_enc_for(num_layers)
        ctor = {18: torchvision.models.resnet18,
                34: torchvision.models.resnet34,
                50: torchvision.models.resnet50}[num_layers]
        self.encoder = ctor(weights=None)
        if num_input_images > 1:
            self.encoder.conv1 = nn.Conv2d(num_input_images * 3, 64, kernel_size=7,
                                           stride=2, padding=3, bias=False)

    def forward(self, input_image):
        e = self.encoder
        x = (input_image - 0.45) / 0.225
        f0 = e.relu(e.bn1(e.conv1(x)))
        f1 = e.layer1(e.maxpool(f0))
        f2 = e.layer2(f1)
        f3 = e.layer3(f2)
        f4 = e.layer4(f3)
        return [f0, f1, f2, f3, f4]


class Conv3x3(nn.Module):
    """Reflection-padded 3x3 convolution."""

    def __init__(self, in_channels, out_channels):
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(int(in_channels), int(out_channels), 3)

    def forward(self, x):
        return self.conv(self.pad(x))


class ConvBlock(nn.Module):
    """Conv3x3 followed by ELU."""

    def __init__(self, in_channels, out_channels):
        super().__init__()
        self.conv = Conv3x3(in_channels, out_channels)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x):
        return self.nonlin(self.conv(x))


def upsample(x):
    """Nearest-neighbour 2x upsampling."""
    return F.interpolate(x, scale_factor=2, mode="nearest")


class DepthDecoder(nn.Module):
    """U-Net decoder: sigmoid disparity at scales 0..3 (1/2**s resolution)."""

    def __init__(self, num_ch_enc, scales=range(4)):
        super().__init__()
        self.num_ch_enc = list(num_ch_enc)
        self.num_ch_dec = [16, 32, 64, 128, 256]
        self.scales = list(scales)
        convs = OrderedDict()
        for i in range(4, -1, -1):
            cin = self.num_ch_enc[-1] if i == 4 else self.num_ch_dec[i + 1]
            convs[("upconv", i, 0)] = ConvBlock(cin, self.num_ch_dec[i])
            cin = self.num_ch_dec[i] + (self.num_ch_enc[i - 1] if i > 0 else 0)
            convs[("upconv", i, 1)] = ConvBlock(cin, self.num_ch_dec[i])
        for s in self.scales:
            convs[("dispconv", s)] = Conv3x3(self.num_ch_dec[s], 1)
        # A plain dict (not registered); the ModuleList gives the keys.
        self.convs = convs
        self.decoder = nn.ModuleList(list(convs.values()))
        self.sigmoid = nn.Sigmoid()

    def forward(self, input_features):
        outputs = {}
        x = input_features[-1]
        for i in range(4, -1, -1):
            x = self.convs[("upconv", i, 0)](x)
            x = [upsample(x)]
            if i > 0:
                x.append(input_features[i - 1])
            x = torch.cat(x, 1)
            x = self.convs[("upconv", i, 1)](x)
            if i in self.scales:
                outputs[("disp", i)] = self.sigmoid(self.convs[("dispconv", i)](x))
        return outputs


class PoseDecoder(nn.Module):
    """Relative pose (axis-angle, translation) from encoder features."""

    def __init__(self, num_ch_enc, num_input_features=1,
                 num_frames_to_predict_for=2):
        super().__init__()
        self.num_ch_enc = list(num_ch_enc)
        self.num_input_features = num_input_features
        self.num_frames_to_predict_for = num_frames_to_predict_for
        convs = OrderedDict()
        convs["squeeze"] = nn.Conv2d(self.num_ch_enc[-1], 256, 1)
        convs[("pose", 0)] = nn.Conv2d(num_input_features * 256, 256, 3, 1, 1)
        convs[("pose", 1)] = nn.Conv2d(256, 256, 3, 1, 1)
        convs[("pose", 2)] = nn.Conv2d(256, 6 * num_frames_to_predict_for, 1)
        self.convs = convs
        self.net = nn.ModuleList(list(convs.values()))
        self.relu = nn.ReLU()

    def forward(self, input_features):
        """``input_features``: list (one per encoder input) of feature lists."""
        last = [f[-1] for f in input_features]
        x = torch.cat([self.relu(self.convs["squeeze"](f)) for f in last], 1)
        for i in range(3):
            x = self.convs[("pose", i)](x)
            if i != 2:
                x = self.relu(x)
        x = x.mean(3).mean(2)
        x = 0.01 * x.view(-1, self.num_frames_to_predict_for, 1, 6)
        return x[..., :3], x[..., 3:]


def disp_to_depth(disp, min_depth=0.1, max_depth=100.0):
    """Sigmoid disparity -> (scaled disparity, depth)."""
    min_disp = 1.0 / max_depth
    max_disp = 1.0 / min_depth
    scaled_disp = min_disp + (max_disp - min_disp) * disp
    return scaled_disp, 1.0 / scaled_disp
