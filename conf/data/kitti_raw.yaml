# KITTI raw drives (depth): data.root=/path/to/kitti_raw data.splits_dir=/path/to/monodepth2/splits
_target_: roadsfm.data.datamodule.KittiRawDataModule
root: ???
splits_dir: ???
split: eigen_zhou
test_split: eigen
image_ext: auto
height: 192
width: 640
batch_size: 8
eval_batch_size: null
num_workers: 4
persistent_workers: true
frame_ids: [0, -1, 1]
frame_strides: [1]   # training pairs at these strides x frame_ids, one drawn per sample ([1, 2]: also pairs two frames apart)
test_frame_ids: [0]   # evaluate.py scores Eigen depth on the target frame alone, as Monodepth2's evaluate_depth
color_augment: true
flip_augment: true
missing_mask: error   # error | skip_homography
val_depth: true
seed: ${seed}
vertical_labels: ${roadsfm.positive:${oc.select:loss.vertical,0}}   # the labels of E_v, where loss.vertical > 0
vehicle_masks: ${roadsfm.positive:${oc.select:loss.vehicle_contact,0}}   # the vehicle masks E_c reads, where loss.vehicle_contact > 0
