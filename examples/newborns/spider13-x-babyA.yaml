id: spider13-x-babyA
body:
  id: Core
  type: Core
  children:
    0:
      id: Leg00Joint
      type: ActiveHinge
      orientation: 90
      children:
        1:
          id: Leg00
          type: FixedBrick
          orientation: -90
          children:
            1:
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
                      id: Leg02Joint
                      type: ActiveHinge
                      orientation: 90
                      children:
                        1:
                          id: Leg02
                          type: FixedBrick
                          orientation: -90
                          children: {}
    1:
      id: Leg10Joint
      type: ActiveHinge
      orientation: 90
      children:
        1:
          id: Leg10
          type: FixedBrick
          orientation: -90
          children:
            1:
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
                      id: Leg12Joint
                      type: ActiveHinge
                      orientation: 90
                      children:
                        1:
                          id: Leg12
                          type: FixedBrick
                          orientation: -90
                          children: {}
    2:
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
                          children: {}
    3:
      id: Leg30Joint
      type: ActiveHinge
      orientation: 90
      children:
        1:
          id: Leg30
          type: FixedBrick
          orientation: -90
          children:
            1:
              id: Body0
              type: FixedBrick
              orientation: 0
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
                          id: Leg10Joint_b
                          type: ActiveHinge
                          orientation: 0
                          children:
                            1:
                              id: Leg10_b
                              type: FixedBrick
                              orientation: 0
                              children: {}
                        3:
                          id: Leg11Joint_b
                          type: ActiveHinge
                          orientation: 0
                          children:
                            1:
                              id: Leg11_b
                              type: FixedBrick
                              orientation: 0
                              children: {}
