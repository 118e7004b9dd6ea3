# python export.py ckpt_path=CKPT [format=onnx|torchscript] [out=DIR]: one graph per network, checked against PyTorch
defaults:
  - _self_
  - paths: default
  - hydra: default

task_name: export
ckpt_path: null
format: onnx        # onnx (needs the [export] extra) | torchscript
out: ${paths.output_dir}   # default: the run folder
opset: 17
check: true         # run each graph on check_images and print its max abs diff to PyTorch
# real frames for the check (two KITTI frames shipped with the tests)
check_images:
  - ${paths.root_dir}/tests/fixtures/kitti/raw/2011_09_26/2011_09_26_drive_unknown_sync/image_02/data/0000000000.png
  - ${paths.root_dir}/tests/fixtures/kitti/raw/2011_09_26/2011_09_26_drive_unknown_sync/image_02/data/0000000001.png
