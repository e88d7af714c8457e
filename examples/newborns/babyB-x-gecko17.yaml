id: babyB-x-gecko17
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
                          id: Leg012Joint
                          type: ActiveHinge
                          orientation: -90
                          children:
                            1:
                              id: Leg012
                              type: FixedBrick
                              orientation: 0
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
