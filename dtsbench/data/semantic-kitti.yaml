# SemanticKITTI label map (the official semantic-kitti-api file's content: raw ids, BGR colours,
# the 19-class learning map and its inverse, ignored classes, the split). Raw ids are the lower
# 16 bits of a .label entry. Moving classes map to their static class for single-scan evaluation.
# dtsbench numbers the 19 classes 0..18 (learning id - 1); learning id 0 ("unlabeled") is IGNORE.
labels:
  0: "unlabeled"
  1: "outlier"
  10: "car"
  11: "bicycle"
  13: "bus"
  15: "motorcycle"
  16: "on-rails"
  18: "truck"
  20: "other-vehicle"
  30: "person"
  31: "bicyclist"
  32: "motorcyclist"
  40: "road"
  44: "parking"
  48: "sidewalk"
  49: "other-ground"
  50: "building"
  51: "fence"
  52: "other-structure"
  60: "lane-marking"
  70: "vegetation"
  71: "trunk"
  72: "terrain"
  80: "pole"
  81: "traffic-sign"
  99: "other-object"
  252: "moving-car"
  253: "moving-bicyclist"
  254: "moving-person"
  255: "moving-motorcyclist"
  256: "moving-on-rails"
  257: "moving-bus"
  258: "moving-truck"
  259: "moving-other-vehicle"
color_map: # bgr
  0: [0, 0, 0]
  1: [0, 0, 255]
  10: [245, 150, 100]
  11: [245, 230, 100]
  13: [250, 80, 100]
  15: [150, 60, 30]
  16: [255, 0, 0]
  18: [180, 30, 80]
  20: [255, 0, 0]
  30: [30, 30, 255]
  31: [200, 40, 255]
  32: [90, 30, 150]
  40: [255, 0, 255]
  44: [255, 150, 255]
  48: [75, 0, 75]
  49: [75, 0, 175]
  50: [0, 200, 255]
  51: [50, 120, 255]
  52: [0, 150, 255]
  60: [170, 255, 150]
  70: [0, 175, 0]
  71: [0, 60, 135]
  72: [80, 240, 150]
  80: [150, 240, 255]
  81: [0, 0, 255]
  99: [255, 255, 50]
  252: [245, 150, 100]
  253: [200, 40, 255]
  254: [30, 30, 255]
  255: [90, 30, 150]
  256: [255, 0, 0]
  257: [250, 80, 100]
  258: [180, 30, 80]
  259: [255, 0, 0]
learning_map:
  0: 0      # "unlabeled"
  1: 0      # "outlier" -> "unlabeled"
  10: 1     # "car"
  11: 2     # "bicycle"
  13: 5     # "bus" -> "other-vehicle"
  15: 3     # "motorcycle"
  16: 5     # "on-rails" -> "other-vehicle"
  18: 4     # "truck"
  20: 5     # "other-vehicle"
  30: 6     # "person"
  31: 7     # "bicyclist"
  32: 8     # "motorcyclist"
  40: 9     # "road"
  44: 10    # "parking"
  48: 11    # "sidewalk"
  49: 12    # "other-ground"
  50: 13    # "building"
  51: 14    # "fence"
  52: 0     # "other-structure" -> "unlabeled"
  60: 9     # "lane-marking" -> "road"
  70: 15    # "vegetation"
  71: 16    # "trunk"
  72: 17    # "terrain"
  80: 18    # "pole"
  81: 19    # "traffic-sign"
  99: 0     # "other-object" -> "unlabeled"
  252: 1    # "moving-car" -> "car"
  253: 7    # "moving-bicyclist" -> "bicyclist"
  254: 6    # "moving-person" -> "person"
  255: 8    # "moving-motorcyclist" -> "motorcyclist"
  256: 5    # "moving-on-rails" -> "other-vehicle"
  257: 5    # "moving-bus" -> "other-vehicle"
  258: 4    # "moving-truck" -> "truck"
  259: 5    # "moving-other-vehicle" -> "other-vehicle"
learning_map_inv: # learning id -> raw id (for writing submissions)
  0: 0      # "unlabeled", and others ignored
  1: 10     # "car"
  2: 11     # "bicycle"
  3: 15     # "motorcycle"
  4: 18     # "truck"
  5: 20     # "other-vehicle"
  6: 30     # "person"
  7: 31     # "bicyclist"
  8: 32     # "motorcyclist"
  9: 40     # "road"
  10: 44    # "parking"
  11: 48    # "sidewalk"
  12: 49    # "other-ground"
  13: 50    # "building"
  14: 51    # "fence"
  15: 70    # "vegetation"
  16: 71    # "trunk"
  17: 72    # "terrain"
  18: 80    # "pole"
  19: 81    # "traffic-sign"
learning_ignore: # learning ids left out of the confusion matrix
  0: True   # "unlabeled", and others ignored
  1: False
  2: False
  3: False
  4: False
  5: False
  6: False
  7: False
  8: False
  9: False
  10: False
  11: False
  12: False
  13: False
  14: False
  15: False
  16: False
  17: False
  18: False
  19: False
split: # sequence numbers
  train: [0, 1, 2, 3, 4, 5, 6, 7, 9, 10]
  valid: [8]
  test: [11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21]
