from setuptools import find_packages, setup

PACKAGE = 'ici_localizer'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', ['config/localizer.yaml']),
        (f'share/{PACKAGE}/launch', ['launch/localizer.launch.py']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ici maintainers',
    maintainer_email='maintainers@ici.invalid',
    description='Camera pose from tracked landmarks with unknown, varying intrinsics (inner camera invariants).',
    license='Apache-2.0',
    python_requires='>=3.11',
    entry_points={'console_scripts': [
        'ici_localizer = ici_localizer.node:main',
        'ici_localizer_managed = ici_localizer.managed:main',
        'ici-pose-report = ici_localizer.report:main',
        'ici-map-from-bag = ici_localizer.map_from_bag:main',
    ]},
)
