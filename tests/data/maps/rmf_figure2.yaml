# An Open-RMF nav graph with the shape of Qi & Poole's Figure 2 on level L1
# (A-B slow, A-C, a door between C and D, D-B), and a lift from D to level L2.
building_name: figure2-rmf
levels:
  L1:
    vertices:
      - [0.0, 0.0, {name: A, is_holding_point: false}]
      - [3.0, 7.0, {name: B, is_charger: true}]
      - [0.0, 2.0, {name: C}]
      - [3.0, 6.0, {name: D, lift: lift_a}]
    lanes:
      - [0, 1, {speed_limit: 0.5}]
      - [1, 0, {speed_limit: 0.5}]
      - [0, 2, {}]
      - [2, 0, {}]
      - [2, 3, {door_name: lab_door}]
      - [3, 2, {door_name: lab_door}]
      - [3, 1, {speed_limit: 0.0}]
      - [1, 3, {mutex: ""}]
  L2:
    vertices:
      - [3.0, 6.0, {name: D2, lift: lift_a}]
      - [5.0, 6.0, {name: E}]
      - [5.0, 8.0, {name: ""}]
    lanes:
      - [0, 1, {}]
      - [1, 2, {orientation_constraint: forward}]
