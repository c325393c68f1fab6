"""featrecon.models: depth network (encoder + decoders), VO network."""
from featrecon.models.depth_net import DepthNet
from featrecon.models.encoders import ResNet50Half, build_encoder, convert_torchvision_resnet50
from featrecon.models.vo_net import VONet

__all__ = ["DepthNet", "VONet", "build_encoder", "ResNet50Half", "convert_torchvision_resnet50"]
