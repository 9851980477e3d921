# The result tables of Dewan & Burgard, "DeepTemporalSeg: Temporally Consistent Semantic Segmentation
# of 3D LiDAR Scans" (../shared/paper/DeepTemporalSeg.tex), as data: point IoU % per class, "-" where the
# paper shows a dash (no instance of the class in that sequence). `dtsbench reproduce` prints them
# beside its own numbers.

table2:
  caption: "Table II: IoU % on the SqueezeSeg data set (KITTI front view, 64 x 512), val list"
  classes: [car, pedestrian, cyclist]
  rows:
    SqueezeSeg: [60.9, 22.8, 26.4]
    SqueezeSeg w/ CRF: [64.6, 21.8, 25.1]
    PointSeg: [67.4, 19.2, 32.7]
    PointSeg w/ RANSAC: [67.3, 23.9, 38.7]
    SqueezeSegV2: [73.2, 27.8, 33.6]
    DBLiDARNet: [75.1, 47.4, 45.4]
  ours: DBLiDARNet

table3:
  caption: "Table III: ablations of DBLiDARNet, IoU % on the SqueezeSeg data set (64 x 512), val list"
  classes: [car, pedestrian, cyclist]
  rows:                                  # paper row -> dtsbench preset (dtsbench train --preset)
    100 Layer Tiramisu: [74.2, 48.7, 43.7]
    TD block: [72.2, 48.3, 41.2]
    Down-sample 8x: [74.1, 43.8, 39.7]
    Down-sample width 4x: [74.7, 45.0, 38.6]
    db_3 depth separable: [74.2, 49.2, 36.8]
    db_3 + db_2 depth separable: [73.6, 41.2, 33.2]
    DBLiDARNet: [75.1, 47.4, 45.4]
  presets:
    TD block: td-block
    Down-sample 8x: downsample-8x
    Down-sample width 4x: downsample-width-4x
    db_3 depth separable: db3-depth-separable
    db_3 + db_2 depth separable: db3-db2-depth-separable
    DBLiDARNet: dblidarnet

table4:
  caption: "Table IV: IoU % on KITTI tracking, DBLiDARNet and the binary object Bayes filter (64 x 324), two folds"
  classes: [car, pedestrian, cyclist]
  # sequence: [DBLiDARNet car, pedestrian, cyclist, Bayes filter car, pedestrian, cyclist]
  rows:
    "0000": [76.2, 2.0, 29.6, 79.2, 2.0, 23.6]
    "0002": [54.9, 37.0, 0.0, 55.3, 46.9, 0.0]
    "0003": [75.2, "-", "-", 75.5, "-", "-"]
    "0004": [66.6, 40.8, 35.2, 69.1, 47.4, 53.2]
    "0005": [70.1, "-", "-", 70.0, "-", "-"]
    "0006": [87.2, "-", "-", 87.1, "-", "-"]
    "0007": [83.2, 28.2, "-", 83.5, 32.7, "-"]
    "0008": [66.9, "-", "-", 69.9, "-", "-"]
    "0009": [71.9, 18.6, "-", 72.9, 21.6, "-"]
    "0010": [72.4, 0.0, 0.0, 75.1, 0.0, 0.0]
    "0011": [88.4, 15.6, "-", 89.6, 15.3, "-"]
    "0012": [51.5, 0.0, 4.0, 58.5, 0.0, 1.6]
    "0013": [24.2, 50.7, 39.5, 31.3, 50.6, 41.1]
    "0014": [89.6, 40.2, "-", 86.3, 42.6, "-"]
    "0015": [83.9, 70.1, 5.0, 85.7, 72.5, 5.0]
    "0016": [63.8, 75.3, 54.5, 64.1, 77.0, 60.7]
    "0017": ["-", 81.8, 0.0, "-", 83.7, 0.0]
    "0018": [84.7, "-", "-", 84.7, "-", "-"]
    "0019": [68.4, 66.2, 36.9, 74.0, 66.1, 37.8]
    "0020": [69.1, "-", "-", 69.4, "-", "-"]
