"""PiCo-Sim: the MuJoCo robot cell shared by the data set and active evaluation.

API in one place (each module holds one concept)::

    from pico_lab.sim.cell import InspectionCell, CellConfig      # build + compile the cell (MjSpec)
    from pico_lab.sim.objects import template                     # procedural categories
    from pico_lab.sim.defects import DefectSampler, apply_defects # defects on the +x side
    from pico_lab.sim.ik import ArmIK, view_rotation              # mink IK: orientation -> joints
    from pico_lab.sim.motion import drive_to                      # actuated move through physics
    from pico_lab.sim.render import CellRenderer                  # RGB + occlusion-aware defect mask

    cell = InspectionCell(template("Car"))          # UR5e + 2F-85 + camera + backdrop + all light rigs
    cell.settle_gripper()                           # close the fingers on the stud (physics)
    renderer, ik = CellRenderer(cell), ArmIK(cell)
    cell.apply_object(template("Car").instance(rng)); renderer.upload_textures()
    apply_defects(cell, [DefectSampler(cell).sample(rng)])
    q = ik.solve_view(240, tilt_deg=(2.0, -1.0))    # turntable view A240, slightly tilted
    drive_to(cell, q)                               # active loop: actuators until settled
    cell.set_arm_qpos(q)                            # data rendering: teleport (same settled pose)
    cell.set_rig("I07"); image = renderer.rgb(); mask = renderer.defect_mask()

:mod:`pico_lab.sim.dataset` renders the data set in M2AD layout; :mod:`pico_lab.sim.lights`
defines the illumination rigs I01..I10.
"""
