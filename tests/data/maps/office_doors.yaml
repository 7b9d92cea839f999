# A planner-svc map in YAML: two routes from the lobby to the lab, one through a door.
name: office-doors
version: "1"
vertices:
  - {id: lobby, name: Lobby, x: 0, y: 0}
  - {id: hall, x: 4, y: 0}
  - {id: lab, name: Lab, x: 4, y: 3}
  - {id: stairs, x: 0, y: 3}
edges:
  - {id: lobby-hall, from: lobby, to: hall, weight: 4}
  - {id: lobby-stairs, from: lobby, to: stairs, weight: 3}
  - {id: stairs-lab, from: stairs, to: lab, weight: 9, directed: true}
switches:
  - {id: lab-door, from: hall, to: lab, p_open: 0.75, weight: 3, name: Lab door}
