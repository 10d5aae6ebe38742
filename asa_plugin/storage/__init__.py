"""Storage: what every floor above writes and reads, with the standard library only. ``files``
writes atomically (a temporary file, then a rename), locks run folders and tells the machine's
faults (disk full, read-only) from the code's; ``names`` keeps names that become file and folder
names safe and paths inside their folder; ``plain_state`` writes state as plain data that cannot
run code when read (JSON plus ``.npz`` arrays, weights through ``torch.load(weights_only=True)``),
with its encoder (``plain_data``, and the ``checkpointable`` mark) and decoder (``plain_decode``).

``from asa_plugin.storage import atomic_path, checkpointable, read_state, write_state, ...``
imports the module on first access.
"""

from asa_plugin.lazy import lazy_exports

__all__ = ["NotPlainData", "StateError", "atomic_path", "atomic_write_text", "checkpointable", "dumps", "loads", "lock_run_dir", "read_state", "read_weights", "unlock_run_dir", "write_state", "write_weights"]

__getattr__, __dir__ = lazy_exports(__name__, {
    "atomic_path": "files", "atomic_write_text": "files", "lock_run_dir": "files",
    "unlock_run_dir": "files", "checkpointable": "plain_data", "NotPlainData": "plain_data",
    "StateError": "plain_data", "dumps": "plain_state", "loads": "plain_state", "read_state":
    "plain_state", "write_state": "plain_state", "read_weights": "plain_state",
    "write_weights": "plain_state"
})
