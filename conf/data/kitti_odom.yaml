# KITTI odometry sequences (VO): data.root=/path/to/kitti_odometry/dataset data.splits_dir=/path/to/monodepth2/splits
_target_: roadsfm.data.datamodule.KittiOdometryDataModule
root: ???
splits_dir: ???
split: odom
test_file: test_files_09.txt
camera: color
height: 192
width: 640
batch_size: 8
eval_batch_size: null
num_workers: 4
persistent_workers: true
frame_ids: [0, -1, 1]
frame_strides: [1]   # training pairs at these strides x frame_ids, one drawn per sample ([1, 2]: also pairs two frames apart)
color_augment: true
flip_augment: true
missing_mask: error   # error | skip_homography
val_depth: false
seed: ${seed}
vertical_labels: ${roadsfm.positive:${oc.select:loss.vertical,0}}   # the labels of E_v, where loss.vertical > 0
vehicle_masks: ${roadsfm.positive:${oc.select:loss.vehicle_contact,0}}   # the vehicle masks E_c reads, where loss.vehicle_contact > 0
