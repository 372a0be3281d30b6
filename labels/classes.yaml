# The harvest taxonomy: what the on-board detector reports and what reviewers label.
# Ids are the positions in this list (0..n-1) and are what YOLO labels and data.yaml use.
# Aliases map names found in other datasets and tools onto these classes (case, spaces, "-" and "_"
# are ignored when matching). Protected classes are never swallowed by a larger box of another class
# in the merge filter, and their merges are reviewed first.
version: 1
classes:
  - name: boat
    colour: "#1f77b4"
    aliases: [boats, small boat, motorboat, motor boat, sailboat, sail boat, dinghy, kayak, canoe, rowboat, vessel]
  - name: ship
    colour: "#9467bd"
    aliases: [ships, large ship, cargo ship, ferry, tanker, container ship, barge]
  - name: buoy
    colour: "#ff7f0e"
    aliases: [buoys, marker buoy, life buoy, lifebuoy, life ring]
  - name: swimmer
    colour: "#2ca02c"
    protected: true
    aliases: [swimmers, person in water, man in water, persons in water]
  - name: drowning_person
    colour: "#d62728"
    protected: true
    aliases: [drowning person, drowning, drowning people, person in distress, victim]
  - name: garbage
    colour: "#8c564b"
    aliases: [trash, litter, debris, floating garbage, floating debris, waste, plastic]
