# The embedded procedural road world (KITTI odometry layout, exact GT). Generated on first use
# into ${paths.data_dir}/synthetic/<preset>-<hash>/ and never regenerated once complete; only the
# splits a command reads are rendered (train and val for training, test when evaluate.py needs it).
# data.root=DIR reads a world that `python -m roadsfm.data.synthetic --out DIR` wrote.
_target_: roadsfm.data.datamodule.SyntheticDataModule
root: ${paths.data_dir}/synthetic
preset: default
world: {}
generate: true
height: 192
width: 640
batch_size: 8
eval_batch_size: null
num_workers: 2
persistent_workers: true
frame_ids: [0, -1, 1]
frame_strides: [1]   # training pairs at these strides x frame_ids, one drawn per sample ([1, 2]: also pairs two frames apart)
test_frame_ids: [0]   # the world's test lists hold every frame (evaluate.py pairs them itself)
color_augment: true
flip_augment: true
missing_mask: error   # error | skip_homography
val_depth: true
seed: ${seed}
vertical_labels: ${roadsfm.positive:${oc.select:loss.vertical,0}}   # the labels of E_v, where loss.vertical > 0
vehicle_masks: ${roadsfm.positive:${oc.select:loss.vehicle_contact,0}}   # the vehicle masks E_c reads, where loss.vehicle_contact > 0
