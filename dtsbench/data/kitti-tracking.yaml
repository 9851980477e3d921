# KITTI tracking object types (label_02 column 3) -> dtsbench OBJECTS class, or "ignore".
# Points inside a box take its class; points inside only "ignore" boxes, and points outside the
# left colour camera's image, are not scored. Points in no box (and in the image) are background.
types:
  Car: car
  Pedestrian: pedestrian
  Cyclist: cyclist
  Van: ignore
  Truck: ignore
  Tram: ignore
  Person_sitting: ignore
  Person: ignore        # the tracking labels' spelling of Person_sitting
  Misc: ignore
  DontCare: ignore
# DontCare lines carry no 3D box, only a 2D image region of unlabelled objects; with this switch on,
# points that project into such a region (and lie in no scored box) are ignored as well.
dontcare_regions: true
# The image that bounds the labelled field of view: P2's image, width x height in pixels.
image_size: [1242, 375]
