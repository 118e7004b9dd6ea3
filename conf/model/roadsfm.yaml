# RoadSfMModule: Depth-CNN, Pose-CNN and Ground-CNN (METHOD.md, "Networks").
_target_: roadsfm.module.RoadSfMModule
depth_net:
  _target_: roadsfm.models.DepthNet
  num_layers: 18
  pretrained: false
  min_depth: 0.1
  max_depth: 100.0
  init_depth: null     # metres to start at; null: Monodepth2's initialisation
  fused_elu: true      # the decoder's ELUs as one compiled loop on CPUs (ATen's expm1 is slow there); the same values
pose_net:
  _target_: roadsfm.models.PoseNet
  num_layers: 18
  pretrained: ${model.depth_net.pretrained}
  output_scale: 0.01   # Monodepth2's scaling of the pose decoder's outputs
  translation_scale: null   # a separate factor for the translation outputs; null: output_scale
  input_downsample: 1       # average-pool the pair by this factor before the encoder; 1: the paper's full resolution
  correlation_radius: 0     # > 0: a motion branch, the two images' local correlation over +-r cells of 4 px fed to the encoder; 0: the paper's
  correlation_channels: 16  # the motion branch's feature width
ground_net:
  _target_: roadsfm.models.GroundNet
  num_layers: 18
  pretrained: ${model.depth_net.pretrained}
  normal_prior: ${normal_prior}
  height_prior: ${camera_height}
  angle_scale: 0.02    # rad of pitch / roll per unit of the head's output
  height_scale: 0.05   # m of camera height per unit
  pool_grid: [1, 1]    # rows, cols of the average pooling before the head: [1, 1] is the paper's global pooling
  learn_mounting: false   # one learned (pitch, roll, height) offset shared by all frames: the car's mounting against the calibration
frame_ids: ${data.frame_ids}
camera_height: ${camera_height}
nonfinite: raise   # raise | skip
log_images_every_n_epochs: 1
channels_last: auto          # NHWC on GPUs, on AVX-512 CPUs and for native bf16; NCHW on AVX2 CPUs in float32 (roadsfm.hardware); true | false to force
ground_warmup_steps: 0       # optimizer steps with the Ground-CNN held at its initial output (the prior)
fused_photometric: true      # all scales and sources warped and scored at once (the same numbers as the plain loop)
ground_unflipped: true       # the Ground-CNN sees flipped training samples mirrored back (a mounting roll stays learnable)
compile_photometric: true    # torch.compile the fused SSIM + L1 + minimum: faster steps after a one-off compile (~30-80 s)
