"""featrecon.models: depth network (encoder + decoders), VO network, dense descriptor."""
from featrecon.models.depth_net import DepthNet
from featrecon.models.descriptor_net import WeerasekeraDescriptor
from featrecon.models.encoders import ResNet50Half, build_encoder, convert_torchvision_resnet50
from featrecon.models.vo_net import VONet

__all__ = ["DepthNet", "VONet", "WeerasekeraDescriptor", "build_encoder", "ResNet50Half",
           "convert_torchvision_resnet50"]
