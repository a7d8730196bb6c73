# The paper's own SphereDepth on 3D60 (Tables 2-5): its shared-weight kernel on canonical slot
# frames and faceted (nearest) output; the reference row of the ablation_*.yaml files.
base: 3d60.yaml
model: {kernel: mesh, labelling: canonical, interpolation: nearest}
