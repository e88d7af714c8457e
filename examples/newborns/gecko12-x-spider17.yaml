id: gecko12-x-spider17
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
              orientation: 0
              children:
                1:
                  id: Body1
                  type: FixedBrick
                  orientation: 0
                  children:
                    1:
                      id: BodyJoint2
                      type: ActiveHinge
                      orientation: 90
                      children:
                        1:
                          id: Body2
                          type: FixedBrick
                          orientation: -90
                          children:
                            2:
                              id: Leg10Joint
                              type: ActiveHinge
                              orientation: 0
                              children:
                                1:
                                  id: Leg10
                                  type: FixedBrick
                                  orientation: 0
                                  children:
                                    1:
                                      id: Leg101Joint
                                      type: ActiveHinge
                                      orientation: 90
                                      children:
                                        1:
                                          id: Leg101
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
                                  children:
                                    1:
                                      id: Leg111Joint
                                      type: ActiveHinge
                                      orientation: 90
                                      children:
                                        1:
                                          id: Leg111
                                          type: FixedBrick
                                          orientation: -90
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
          children:
            1:
              id: Leg20Joint
              type: ActiveHinge
              orientation: 90
              children:
                1:
                  id: Leg20
                  type: FixedBrick
                  orientation: -90
                  children:
                    1:
                      id: Leg21Joint
                      type: ActiveHinge
                      orientation: 0
                      children:
                        1:
                          id: Leg21
                          type: FixedBrick
                          orientation: 0
                          children:
                            1:
                              id: Leg22Joint
                              type: ActiveHinge
                              orientation: 90
                              children:
                                1:
                                  id: Leg22
                                  type: FixedBrick
                                  orientation: -90
                                  children:
                                    1:
                                      id: Leg23Joint
                                      type: ActiveHinge
                                      orientation: 0
                                      children:
                                        1:
                                          id: Leg23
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
          children:
            1:
              id: Leg011Joint
              type: ActiveHinge
              orientation: 90
              children:
                1:
                  id: Leg011
                  type: FixedBrick
                  orientation: -90
                  children: {}
