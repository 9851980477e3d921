# The paper's objects task (background, car, pedestrian, cyclist) on SemanticKITTI, as a data
# config of the official semantic-kitti-api (``evaluate_semantics.py --datacfg THIS_FILE``), so
# that the API scores dtsbench's objects predictions (``--classes objects --save-predictions``).
# Made from semantic-kitti.yaml and semantic-kitti-objects.yaml (tests check they agree).
#
# Learning ids: 0 unlabeled (ignored, as in the 19-class file), 1 background, 2 car,
# 3 pedestrian, 4 cyclist (dtsbench's OBJECTS id + 1). The predictions dtsbench writes use the
# raw ids of learning_map_inv: background 40 (a raw id this map sends to background; SemanticKITTI
# calls it "road"), car 10, pedestrian 30 (person), cyclist 31 (bicyclist; this map sends both
# bicyclist 31 and motorcyclist 32 to cyclist, and bicycle / motorcycle without a rider to
# background). A point dtsbench dropped (non-finite coordinates) is written 0 (unlabeled).
#
# The API's per-class IoUs then equal dtsbench's. Its mean ("IoU avg") is over the 4 learning
# classes, background included; dtsbench's objects mIoU is over car, pedestrian and cyclist.
labels:
  0: "unlabeled"
  40: "background"
  10: "car"
  30: "pedestrian"
  31: "cyclist"
color_map: # bgr
  0: [0, 0, 0]
  40: [200, 200, 200]
  10: [51, 178, 25]
  30: [0, 140, 255]
  31: [242, 89, 38]
learning_map: # raw SemanticKITTI id -> learning id
  0: 0   # "unlabeled" -> "unlabeled"
  1: 0   # "outlier" -> "unlabeled"
  10: 2   # "car" -> "car"
  11: 1   # "bicycle" -> "background"
  13: 1   # "bus" -> "background"
  15: 1   # "motorcycle" -> "background"
  16: 1   # "on-rails" -> "background"
  18: 1   # "truck" -> "background"
  20: 1   # "other-vehicle" -> "background"
  30: 3   # "person" -> "pedestrian"
  31: 4   # "bicyclist" -> "cyclist"
  32: 4   # "motorcyclist" -> "cyclist"
  40: 1   # "road" -> "background"
  44: 1   # "parking" -> "background"
  48: 1   # "sidewalk" -> "background"
  49: 1   # "other-ground" -> "background"
  50: 1   # "building" -> "background"
  51: 1   # "fence" -> "background"
  52: 0   # "other-structure" -> "unlabeled"
  60: 1   # "lane-marking" -> "background"
  70: 1   # "vegetation" -> "background"
  71: 1   # "trunk" -> "background"
  72: 1   # "terrain" -> "background"
  80: 1   # "pole" -> "background"
  81: 1   # "traffic-sign" -> "background"
  99: 0   # "other-object" -> "unlabeled"
  252: 2   # "moving-car" -> "car"
  253: 4   # "moving-bicyclist" -> "cyclist"
  254: 3   # "moving-person" -> "pedestrian"
  255: 4   # "moving-motorcyclist" -> "cyclist"
  256: 1   # "moving-on-rails" -> "background"
  257: 1   # "moving-bus" -> "background"
  258: 1   # "moving-truck" -> "background"
  259: 1   # "moving-other-vehicle" -> "background"
learning_map_inv: # learning id -> raw id (what dtsbench writes)
  0: 0
  1: 40
  2: 10
  3: 30
  4: 31
learning_ignore: # learning ids left out of the confusion matrix
  0: True
  1: False
  2: False
  3: False
  4: False
split: # sequence numbers (as in semantic-kitti.yaml)
  train: [0, 1, 2, 3, 4, 5, 6, 7, 9, 10]
  valid: [8]
  test: [11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21]
