"""sitl: the physical models of quadlink (airframe, rigid body, motors, sensors, environment).

The ground floor of the project: it knows nothing of MAVLink, estimation or control.
Conventions: NED world frame, FRD body frame, ZYX Euler angles (roll phi, pitch theta, yaw psi) as in
Beard, state order ``[pn, pe, pd, u, v, w, phi, theta, psi, p, q, r]``, quaternions ``[w, x, y, z]``,
SI units inside.
"""
