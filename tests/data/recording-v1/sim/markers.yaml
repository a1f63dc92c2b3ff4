# piflog markers: the ArUco markers M1 (gripper), M2 (crate top) and M3
# (crate side) for `piflog record real --markers FILE`; sizes are the black square's
# side in metres. `piflog scene --markers -o FILE` writes the scene's.
dictionary: DICT_4X4_50  # a small dictionary: robust ids at low resolution
size_m: 0.05  # side of the black square (5 cm)
ids: {m1: 1, m2: 2, m3: 3}  # the id of each role
sizes_m: {m3: 0.06}  # per role, where it differs from size_m
# end of the piflog markers file
