id: gecko7-x-spider13
body:
  id: Core
  type: Core
  children:
    1:
      id: BodyJoint0
      type: ActiveHinge
      orientation: 90
      children:
        1:
          id: Body0
          type: FixedBrick
          orientation: -90
          children:
            1:
              id: BodyJoint1
              type: ActiveHinge
              orientation: 90
              children:
                1:
                  id: Body1
                  type: FixedBrick
                  orientation: -90
                  children:
                    2:
                      id: Leg10Joint
                      type: ActiveHinge
                      orientation: 0
                      children:
                        1:
                          id: Leg30
                          type: FixedBrick
                          orientation: 0
                          children:
                            1:
                              id: Leg31Joint
                              type: ActiveHinge
                              orientation: 0
                              children:
                                1:
                                  id: Leg31
                                  type: FixedBrick
                                  orientation: 0
                                  children:
                                    1:
                                      id: Leg32Joint
                                      type: ActiveHinge
                                      orientation: 90
                                      children:
                                        1:
                                          id: Leg32
                                          type: FixedBrick
                                          orientation: -90
                                          children: {}
                    3:
                      id: Leg11Joint
                      type: ActiveHinge
                      orientation: 0
                      children:
                        1:
                          id: Leg11
                          type: FixedBrick
                          orientation: 0
                          children: {}
    2:
      id: Leg00Joint
      type: ActiveHinge
      orientation: 0
      children:
        1:
          id: Leg00
          type: FixedBrick
          orientation: 0
          children: {}
    3:
      id: Leg01Joint
      type: ActiveHinge
      orientation: 0
      children:
        1:
          id: Leg01
          type: FixedBrick
          orientation: 0
          children: {}
