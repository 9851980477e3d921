# The SqueezeSeg range-image set (label channel, index 5 of 64x512x6): value -> OBJECTS class.
# 0 is "unknown" in that set and is the background class the paper trains on.
labels:
  0: background
  1: car
  2: pedestrian
  3: cyclist
