# The paper's car / pedestrian / cyclist task on SemanticKITTI: each of the 19 learning classes
# (by name, from semantic-kitti.yaml) -> a class of dtsbench's OBJECTS set. Learning classes not
# listed are background; "unlabeled" (learning id 0) stays ignored. Moving classes already map to
# their static class in the learning map, so moving cars are cars here too.
default: background
map:
  car: car
  person: pedestrian
  bicyclist: cyclist
  motorcyclist: cyclist
