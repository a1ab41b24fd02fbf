"""One OAK device shared by the rig's cameras on its sockets.

depthai runs one pipeline per device, and a device opened once cannot be opened again: a second
``dai.Device(info)`` of the same device fails (``X_LINK_DEVICE_ALREADY_IN_USE``) while the first
is open. So the cameras of one device (say the colour sensor on ``CAM_A`` as the wrist camera and
a mono sensor on ``CAM_B`` as a second one) share one :class:`OakDevice`: the first camera to
connect opens the device and builds one pipeline with an output for every member's socket, and
starts it; the others attach to it; the last to close stops the pipeline and closes the device.

Cameras are grouped by the device they ask for (``device_id``; none: the only attached device)
when the rig's drivers are built (:func:`share_devices`, called by the factory), since every
output must be in the pipeline before it starts.
"""

from __future__ import annotations

from hybrid_handeye.drivers.errors import DriverError


def import_depthai():
    try:
        import depthai
    except ImportError as exc:
        raise DriverError(f"the OAK driver needs the 'depthai' package (v3): pip install depthai ({exc}).") from None
    return depthai


def device_record(info) -> dict:
    """Plain description of a ``dai.DeviceInfo``."""
    return {
        "id": str(info.getDeviceId()),
        "name": str(getattr(info, "name", "")),
        "state": enum_name(getattr(info, "state", "")),
        "protocol": enum_name(getattr(info, "protocol", "")),
        "platform": enum_name(getattr(info, "platform", "")),
    }


def enum_name(v) -> str:
    name = getattr(v, "name", None)
    return str(name if name is not None else v).replace("X_LINK_", "")


def list_devices(dai=None) -> list:
    """``dai.Device.getAllAvailableDevices()`` (fast; never a 10 s search)."""
    dai = dai or import_depthai()
    try:
        return list(dai.Device.getAllAvailableDevices())
    except RuntimeError as exc:
        raise DriverError(f"depthai could not list OAK devices ({exc}). Check the USB permissions "
                          "(udev rules) and the connection.") from None


def find_device(device_id: str | None, dai=None):
    """The ``DeviceInfo`` matching ``device_id`` (DeviceId or name), or the only device when
    ``device_id`` is None; a :class:`DriverError` listing what was found otherwise."""
    infos = list_devices(dai)
    found = [device_record(i) for i in infos]
    listing = "; ".join(f"{d['id']} (name {d['name'] or '-'}, {d['state']})" for d in found) or "none"
    if device_id is None:
        if len(infos) == 1:
            return infos[0]
        if not infos:
            raise DriverError("no OAK device found. Check the USB cable (USB3, powered hub for "
                              "OAK-D), the udev rules, that no other program holds the camera, "
                              "and for PoE models the network; 'handeye devices' lists what is "
                              "attached.")
        raise DriverError(f"several OAK devices are attached ({listing}); set device_id for this "
                          "camera in the rig file.")
    for info, rec in zip(infos, found):
        if device_id in (rec["id"], rec["name"]):
            return info
    raise DriverError(f"OAK device {device_id!r} not found; found: {listing}. Check the device id "
                      "in the rig file ('handeye devices' lists attached devices), the cable, and "
                      "that no other program is using the camera.")


class OakDevice:
    """The device and pipeline behind one or more :class:`drivers.oak.OakCamera`."""

    def __init__(self, requested_id: str | None):
        self.requested_id = requested_id
        self.members: list = []
        self._attached: set[int] = set()
        self.dai = None
        self.info = None
        self.device = None
        self.pipeline = None

    def add(self, cam) -> None:
        """Make ``cam`` one of this device's cameras (before anything connects)."""
        if self.device is not None:
            raise DriverError(f"the OAK device {self.describe()} is already open; camera {cam.where} "
                              "must be grouped with it before the first camera connects.")
        same = [m for m in self.members if m.socket_name == cam.socket_name]
        if same:
            raise DriverError(f"rig file: {same[0].where} and {cam.where} both name socket {cam.socket_name} of "
                              f"the OAK device {self.describe()}; one sensor delivers one camera's frames. On two "
                              "devices, give each camera its device_id ('handeye devices' lists them); on one "
                              "device, give each camera its own socket.")
        self.members.append(cam)

    def describe(self) -> str:
        return self.requested_id or "(the only attached device)"

    def attach(self, cam) -> None:
        """Open the device and start its pipeline if no member has yet; ``cam`` is then attached."""
        if self.device is None:
            self._open()
        self._attached.add(id(cam))

    def has(self, cam) -> bool:
        """Whether ``cam`` is attached (connected) to the open device."""
        return id(cam) in self._attached

    def detach(self, cam) -> None:
        """``cam`` is done; the last member to detach stops the pipeline and closes the device."""
        self._attached.discard(id(cam))
        if not self._attached:
            self.close()

    def _open(self) -> None:
        dai = self.dai = import_depthai()
        self.info = find_device(self.requested_id, dai)
        rec = device_record(self.info)
        try:
            self.device = dai.Device(self.info)
        except RuntimeError as exc:
            names = ", ".join(m.where for m in self.members)
            raise DriverError(f"OAK device {rec['id']} was found but could not be opened ({exc}). Another "
                              f"program may be using it (close it, or unplug and replug the device); the rig's "
                              f"cameras on it ({names}) share one connection.") from None
        try:
            self.pipeline = dai.Pipeline(self.device)
            calib = self.device.readCalibration()
            for m in self.members:
                m.prepare_output(dai, self.device, calib, self.pipeline, rec)
            self._start(rec)
        except BaseException:
            self.close()
            raise

    def _start(self, rec: dict) -> None:
        try:
            self.pipeline.start()
        except RuntimeError as exc:
            outputs = "; ".join(f"{m.where}: {m.resolution[0]}x{m.resolution[1]} at {m.fps:g} fps on "
                                f"{m.socket_name}" for m in self.members)
            raise DriverError(f"the OAK pipeline of device {rec['id']} ({outputs}) did not start ({exc}); try a "
                              "resolution/fps the sensor supports.") from None

    def close(self) -> None:
        if self.pipeline is not None:
            try:
                self.pipeline.stop()
            except RuntimeError:
                pass
        if self.device is not None:
            try:
                self.device.close()
            except RuntimeError:
                pass
        self.pipeline = self.device = None
        self._attached.clear()
        for m in self.members:
            m.forget_output()


def share_devices(cameras) -> None:
    """Group OAK cameras that ask for the same device into one :class:`OakDevice` each."""
    groups: dict[str | None, OakDevice] = {}
    for cam in cameras:
        dev = groups.setdefault(cam.requested_id, OakDevice(cam.requested_id))
        dev.add(cam)
        cam.device = dev
    if None in groups and len(groups) > 1:
        alone = ", ".join(m.where for m in groups[None].members)
        raise DriverError(f"rig file: {alone} name no device_id while other OAK cameras do; with several "
                          "devices each camera needs its device_id ('handeye devices' lists them).")
