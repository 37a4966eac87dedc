"""Straightforward numpy reading of the redundant-arm spec (shared/specs/environments.md).

Independent oracle for the golden constants in src/env/redundant_arm.rs tests:
`python3 tools/arm_reference.py` prints them. Written from the spec, not from the Rust code.
"""
import numpy as np

DT = 0.01
LIM = np.pi - np.pi / 6
WALLS = [[0.49, 0.0, 0.02, 0.2], [0.49, 0.8, 0.02, 0.2], [0.0, 0.49, 0.2, 0.02], [0.8, 0.49, 0.2, 0.02]]


class Arm:
    def __init__(self, n=20, walls=True):
        self.n, self.walls = n, walls
        self.L = 1.0 / n
        self.r = 0.95 * self.L
        self.reset()

    def reset(self):
        n = self.n
        self.theta = np.linspace(4 * np.pi / n, np.pi / n, n)
        self.omega = np.zeros(n)
        self.ts = 0
        return self.obs()

    def points(self, theta):
        p = [np.array([0.5, 0.5])]
        phi = np.pi / 2 + np.cumsum(theta)
        for i in range(self.n):
            p.append(p[-1] + self.L * np.array([np.cos(phi[i]), np.sin(phi[i])]))
        return np.array(p)

    def obs(self):
        return np.concatenate([self.theta / np.pi, self.points(self.theta)[-1]])

    def violation(self, nxt):
        cur, new = self.points(self.theta), self.points(nxt)
        if np.linalg.norm(new[-1] - cur[-1]) / 2 + self.omega[-1] > 1.0:
            return "speed"
        if np.any(new < 0) or np.any(new >= 1):
            return "arena"
        if self.walls:
            for x, y, w, h in WALLS:
                for px, py in new:
                    if x < px < x + w and y < py < y + h:
                        return "wall"
        s = new[np.argsort(new[:, 0], kind="stable")]
        for i in range(len(s)):
            for j in range(i + 1, len(s)):
                dx = abs(s[i, 0] - s[j, 0])
                if dx > self.r:
                    break
                if dx + abs(s[i, 1] - s[j, 1]) < self.r:
                    return "self"
        return None

    def step(self, a):
        a = np.clip(np.asarray(a, dtype=float), -1, 1)
        why = None
        for _ in range(2):
            nxt = np.clip(self.theta + self.omega * DT + (a / 2) * DT**2, -LIM, LIM)
            why = self.violation(nxt)
            if why is not None:
                break
            self.omega = (nxt - self.theta) / DT
            self.theta = nxt
        self.ts += 1
        return self.obs(), why is not None or self.ts >= 250, why


def show(name, v):
    print(f"// {name}")
    print("[" + ", ".join(repr(float(x)) for x in v) + "]")


if __name__ == "__main__":
    arm = Arm()
    show("reset obs", arm.reset())
    a = [np.sin(1.7 * i + 0.3) * 1.5 for i in range(20)]
    o, d, why = arm.step(a)
    show("obs after one step of a_i = 1.5 sin(1.7 i + 0.3)", o)
    show("omega after that step", arm.omega)
    print(d, why)
