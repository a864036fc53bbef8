# 3D-FRONT (the packed InstPIFu split) at the paper's settings; optimizer defaults are the paper's.
data:
  root: data/front3d
