# RoadSfMModule: Depth-CNN, Pose-CNN and Ground-CNN (METHOD.md, "Networks").
_target_: roadsfm.module.RoadSfMModule
depth_net:
  _target_: roadsfm.models.DepthNet
  num_layers: 18
  pretrained: false
  min_depth: 0.1
  max_depth: 100.0
pose_net:
  _target_: roadsfm.models.PoseNet
  num_layers: 18
  pretrained: ${model.depth_net.pretrained}
ground_net:
  _target_: roadsfm.models.GroundNet
  num_layers: 18
  pretrained: ${model.depth_net.pretrained}
  normal_prior: ${normal_prior}
  height_prior: ${camera_height}
frame_ids: ${data.frame_ids}
camera_height: ${camera_height}
nonfinite: raise   # raise | skip
log_images_every_n_epochs: 1
channels_last: true          # NHWC convolutions (oneDNN on CPU, tensor cores on GPU)
compile_photometric: false   # torch.compile the SSIM + L1 error: faster steps after a ~30 s compile
